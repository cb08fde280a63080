"""The per-window Chebyshev interpolant of a log-likelihood in α (fit at Lobatto nodes, Clenshaw evaluation)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from svo_infer.model.likelihood.support import _full_support

_DIRECT_MAX = 2048  # evaluation points up to which the direct cosine table is faster (2 cores)


@torch.jit.script
def _clenshaw2(x: torch.Tensor, c: torch.Tensor, dc: torch.Tensor):
    """Σ_k c_k T_k(x) and Σ_k dc_k T_k(x) for coefficient tables (M+1, N), x (..., N)."""
    b1 = torch.zeros_like(x)
    b2 = torch.zeros_like(x)
    d1 = torch.zeros_like(x)
    d2 = torch.zeros_like(x)
    two_x = 2.0 * x
    for k in range(c.shape[0] - 1, 0, -1):
        b0 = two_x * b1 - b2 + c[k]
        b2 = b1
        b1 = b0
        e0 = two_x * d1 - d2 + dc[k]
        d2 = d1
        d1 = e0
    return x * b1 - b2 + c[0], x * d1 - d2 + dc[0]


@torch.jit.script
def _clenshaw1(x: torch.Tensor, c: torch.Tensor):
    """Σ_k c_k T_k(x) for a coefficient table (M+1, N), x (..., N); differentiable in x."""
    b1 = torch.zeros_like(x)
    b2 = torch.zeros_like(x)
    two_x = 2.0 * x
    for k in range(c.shape[0] - 1, 0, -1):
        b0 = two_x * b1 - b2 + c[k]
        b2 = b1
        b1 = b0
    return x * b1 - b2 + c[0]


@torch.jit.script
def _clenshaw2_ordered(x: torch.Tensor, c: torch.Tensor, dc: torch.Tensor, active: list[int]):
    """:func:`_clenshaw2` for windows ordered by degree, highest first: step k runs on the first
    ``active[k]`` windows only (those of degree ≥ k; the others' recurrence is exactly 0 there,
    so the result is the same to the bit)."""
    shape = list(x.shape[:-1])
    b1 = x.new_zeros(shape + [0])
    b2, d1, d2 = b1, b1, b1
    two_x = 2.0 * x
    for k in range(c.shape[0] - 1, 0, -1):
        n = active[k]
        if n == 0:
            continue
        if b1.shape[-1] < n:  # windows of degree k join, their recurrence at 0 so far
            pad = x.new_zeros(shape + [n - b1.shape[-1]])
            b1, b2, d1, d2 = (torch.cat([t, pad], -1) for t in (b1, b2, d1, d2))
        tx = two_x[..., :n]
        b0 = tx * b1 - b2 + c[k, :n]
        b2 = b1
        b1 = b0
        e0 = tx * d1 - d2 + dc[k, :n]
        d2 = d1
        d1 = e0
    if b1.shape[-1] < x.shape[-1]:
        pad = x.new_zeros(shape + [x.shape[-1] - b1.shape[-1]])
        b1, b2, d1, d2 = (torch.cat([t, pad], -1) for t in (b1, b2, d1, d2))
    return x * b1 - b2 + c[0], x * d1 - d2 + dc[0]


@torch.jit.script
def _clenshaw1_ordered(x: torch.Tensor, c: torch.Tensor, active: list[int]):
    """:func:`_clenshaw1` for windows ordered by degree (see :func:`_clenshaw2_ordered`)."""
    shape = list(x.shape[:-1])
    b1 = x.new_zeros(shape + [0])
    b2 = b1
    two_x = 2.0 * x
    for k in range(c.shape[0] - 1, 0, -1):
        n = active[k]
        if n == 0:
            continue
        if b1.shape[-1] < n:
            pad = x.new_zeros(shape + [n - b1.shape[-1]])
            b1, b2 = torch.cat([b1, pad], -1), torch.cat([b2, pad], -1)
        b0 = two_x[..., :n] * b1 - b2 + c[k, :n]
        b2 = b1
        b1 = b0
    if b1.shape[-1] < x.shape[-1]:
        pad = x.new_zeros(shape + [x.shape[-1] - b1.shape[-1]])
        b1, b2 = torch.cat([b1, pad], -1), torch.cat([b2, pad], -1)
    return x * b1 - b2 + c[0]


@dataclass
class ChebyshevLogLik:
    """Per-window Chebyshev interpolants of ``log P(u_n | α)`` on [low, high].

    coeffs : (N, M+1) coefficients c_k of ``Σ_k c_k T_k(x)``, x = (α − mid) / half
    dcoeffs : (N, M+1) coefficients of the x-derivative
    error : (N,) estimated max interpolation error [nats] (size of the last coefficients)
    support : (N, J, 2) optional — per window, the intervals [rad] where the law exists (rows
        padded with NaN); outside them the value is −inf and the derivative 0 (a likelihood of
        zero). None: the whole [low, high] for every window.
    """

    coeffs: torch.Tensor
    dcoeffs: torch.Tensor
    low: float
    high: float
    error: torch.Tensor
    support: torch.Tensor | None = None

    @staticmethod
    def nodes(low: float, high: float, degree: int, dtype=torch.float64) -> torch.Tensor:
        """Chebyshev–Lobatto nodes (degree + 1,) in α [rad], from high to low."""
        j = torch.arange(degree + 1, dtype=dtype)
        x = torch.cos(math.pi * j / degree)
        return 0.5 * (high + low) + 0.5 * (high - low) * x

    @classmethod
    def fit(cls, values: torch.Tensor, low: float, high: float) -> ChebyshevLogLik:
        """Coefficients from values (N, M+1) at :meth:`nodes` (a DCT-I)."""
        N, M1 = values.shape
        M = M1 - 1
        j = torch.arange(M1, dtype=values.dtype)
        C = torch.cos(math.pi * j[:, None] * j[None, :] / M)  # (k, j)
        w = torch.ones(M1, dtype=values.dtype)
        w[0] = w[-1] = 0.5
        coeffs = (2.0 / M) * (values * w) @ C.T
        coeffs = coeffs * w  # halve c_0 and c_M so that p(x) = Σ c_k T_k(x)
        d = torch.zeros_like(coeffs)
        for k in range(M, 0, -1):  # c'_{k-1} = c'_{k+1} + 2k c_k
            nxt = d[:, k + 1] if k + 1 <= M else 0.0
            d[:, k - 1] = nxt + 2 * k * coeffs[:, k]
        d[:, 0] = 0.5 * d[:, 0]
        error = coeffs[:, -4:].abs().sum(-1)
        return cls(coeffs=coeffs, dcoeffs=d, low=float(low), high=float(high), error=error)

    def __len__(self):
        return self.coeffs.shape[0]

    def __getitem__(self, idx):
        sup = None if self.support is None else self.support[idx]
        return ChebyshevLogLik(self.coeffs[idx], self.dcoeffs[idx], self.low, self.high, self.error[idx], sup)

    def scaled(self, w: torch.Tensor) -> ChebyshevLogLik:
        """The interpolants of ``w_n · log P_n`` (w: (N,)): a likelihood raised to a power (a
        power of 0 carries no information, so it also lifts the support restriction)."""
        w = torch.as_tensor(w, dtype=self.coeffs.dtype)
        sup = self.support
        if sup is not None and bool((w == 0).any()):
            sup = sup.clone()
            sup[w == 0] = _full_support(1, sup.shape[1], self.low, self.high)
        return ChebyshevLogLik(self.coeffs * w[:, None], self.dcoeffs * w[:, None], self.low, self.high,
                               self.error * w, sup)

    def with_support(self, support: torch.Tensor | None) -> ChebyshevLogLik:
        """The same interpolants with another support table (see the class docstring)."""
        return ChebyshevLogLik(self.coeffs, self.dcoeffs, self.low, self.high, self.error, support)

    def inside(self, alpha: torch.Tensor) -> torch.Tensor | None:
        """Bool (..., N): alpha (..., N) [rad] lies in the window's support (None: everywhere)."""
        if self.support is None:
            return None
        lo, hi = self.support[..., 0], self.support[..., 1]  # (N, J)
        a = alpha[..., None]
        return ((a >= lo) & (a <= hi)).any(-1)

    def _mask(self, alpha, ll, dll=None):
        inside = self.inside(alpha)
        if inside is None:
            return ll if dll is None else (ll, dll)
        ll = torch.where(inside, ll, torch.full_like(ll, -math.inf))
        if dll is None:
            return ll
        return ll, torch.where(inside, dll, torch.zeros_like(dll))

    def _x(self, alpha):
        half = 0.5 * (self.high - self.low)
        return ((alpha - 0.5 * (self.high + self.low)) / half).clamp(-1.0, 1.0), half

    def __call__(self, alpha: torch.Tensor, with_grad: bool = True):
        """``log P`` and ``d log P / dα`` at alpha (..., N) [rad].

        Without ``with_grad`` only the value (differentiable by autograd, as Pyro's NUTS needs);
        with it, a fused Clenshaw recurrence returns value and analytic derivative.
        """
        x, half = self._x(alpha)
        if not with_grad:
            order, active, top = self._degree_order(x)
            if order is None:
                return self._mask(alpha, _clenshaw1(x, self.coeffs[:, :top].T.contiguous()))
            ll = _clenshaw1_ordered(x.index_select(-1, order), self.coeffs[order].T.contiguous(), active)
            return self._mask(alpha, ll.index_select(-1, torch.argsort(order)))
        if x.numel() <= _DIRECT_MAX and not x.requires_grad:
            # small batches (a few windows × chains, e.g. the steps of a sequential update): one
            # T_k(x) = cos(k arccos x) table instead of M sequential Clenshaw steps (12× fewer
            # kernel launches; agrees to ~1e-13); Clenshaw's fixed cost wins for large batches
            k = torch.arange(self.coeffs.shape[1], dtype=x.dtype)
            T = torch.cos(torch.acos(x)[..., None] * k)
            return self._mask(alpha, (T * self.coeffs).sum(-1), (T * self.dcoeffs).sum(-1) / half)
        order, active, top = self._degree_order(x)
        if order is None:
            ll, dll = _clenshaw2(x, self.coeffs[:, :top].T.contiguous(), self.dcoeffs[:, :top].T.contiguous())
        else:
            ll, dll = _clenshaw2_ordered(x.index_select(-1, order), self.coeffs[order].T.contiguous(),
                                         self.dcoeffs[order].T.contiguous(), active)
            inv = torch.argsort(order)
            ll, dll = ll.index_select(-1, inv), dll.index_select(-1, inv)
        return self._mask(alpha, ll, dll / half)

    def _degree_order(self, x: torch.Tensor):
        """For Clenshaw: the windows ordered by their own degree (the last nonzero coefficient;
        tables are padded to the largest), highest first — or None where that would not pay (small
        batches, ≤ _DIRECT_MAX points, or windows whose degrees are mostly the table's largest) —
        ``active`` (M+1,): how many windows have degree ≥ k, and ``top``: the largest degree + 1
        (columns beyond are all zero). Windows padded far beyond their degree then cost only their
        own steps. Computed once per coefficient table (kept while the table is unchanged)."""
        N, M1 = self.coeffs.shape
        key = (self.coeffs.data_ptr(), self.coeffs._version, N, M1)
        memo = getattr(self, "_order_memo", None)
        if memo is None or memo[0] != key:
            nz = self.coeffs != 0
            deg = torch.where(nz.any(1), M1 - 1 - nz.flip(1).int().argmax(1), 0)
            count = torch.bincount(deg, minlength=M1).flip(0).cumsum(0).flip(0)  # (M1,) windows of degree ≥ k
            active = count.tolist()
            top = int(deg.max()) + 1 if N else 1
            work = sum(active[1:top])  # recurrence steps × windows, ordered vs padded to the top
            order = torch.argsort(deg, descending=True, stable=True) if work < 0.75 * N * (top - 1) else None
            memo = (key, order, active, top)
            self._order_memo = memo
        if x.numel() <= _DIRECT_MAX or N <= 1:
            return None, memo[2], M1
        return memo[1], memo[2], memo[3]


_TABLE_CHUNK = 1 << 21  # T_k(x) entries per block of :func:`evaluate_many` (16 MB in float64)


def evaluate_many(interps: list, alpha: torch.Tensor) -> torch.Tensor:
    """The values (..., N, J) of J interpolants of the same N windows and interval (supports
    ignored) at alpha (..., N) [rad]: one table ``T_k(x)`` per block of windows by the three-term
    recurrence, contracted with all J coefficient tables at once (batched matrix products), in
    place of J Clenshaw recurrences — for the many points of a posterior's draws. Agrees with
    each interpolant's own evaluation to rounding (~1e-15 relative); small batches (≤
    :data:`_DIRECT_MAX` points) evaluate each interpolant."""
    first = interps[0]
    if alpha.numel() <= _DIRECT_MAX or alpha.dim() < 1:
        return torch.stack([f.with_support(None)(alpha, with_grad=False) for f in interps], -1)
    x, _ = first._x(alpha)
    N = x.shape[-1]
    lead = x.shape[:-1]
    xs = x.reshape(-1, N).T.contiguous()  # (N, P)
    P = xs.shape[1]
    M1 = max(f.coeffs.shape[1] for f in interps)
    C = torch.zeros(N, M1, len(interps), dtype=x.dtype)
    for j, f in enumerate(interps):
        C[:, : f.coeffs.shape[1], j] = f.coeffs
    nz = (C != 0).any(-1)  # (N, M1)
    deg = torch.where(nz.any(1), M1 - 1 - nz.flip(1).int().argmax(1), 0)
    order = torch.argsort(deg, descending=True, stable=True)  # blocks of similar degree
    out = torch.empty(N, P, len(interps), dtype=x.dtype)
    per = max(1, _TABLE_CHUNK // max(1, P * M1))
    for s0 in range(0, N, per):
        idx = order[s0:s0 + per]
        K = int(deg[idx].max()) + 1
        xb = xs[idx]  # (n, P)
        T = torch.empty(len(idx), P, K, dtype=x.dtype)
        T[..., 0] = 1.0
        if K > 1:
            T[..., 1] = xb
        for k in range(2, K):
            torch.sub(2 * xb * T[..., k - 1], T[..., k - 2], out=T[..., k])
        out[idx] = torch.bmm(T, C[idx, :K])
    return out.transpose(0, 1).reshape(*lead, N, len(interps))


def _pad(f: ChebyshevLogLik, degree: int) -> ChebyshevLogLik:
    """The same interpolants as a coefficient table of ``degree`` (zeros above their own)."""
    extra = degree + 1 - f.coeffs.shape[1]
    if extra <= 0:
        return f
    z = f.coeffs.new_zeros(f.coeffs.shape[0], extra)
    return ChebyshevLogLik(torch.cat([f.coeffs, z], 1), torch.cat([f.dcoeffs, z], 1), f.low, f.high, f.error.clone(),
                           f.support)
