r"""MaxEnt-IRL likelihood of a window's actions with a Laplace-approximated partition function.

``P(u | α) = exp(R_α(u)) / Z(α)``, ``Z(α) = ∫ exp(R_α(u')) du'``. With ``g, H`` the gradient and
Hessian of ``R_α`` w.r.t. ``u`` (d entries), two Laplace expansions of ``log Z``:

* ``laplace="demo"`` (Levine & Koltun 2012) — expand at the demonstration::

      log P ≈ ½ gᵀ H⁻¹ g + ½ log|−H| − (d/2) log 2π

* ``actions="longitudinal"`` scores the conditional law of the longitudinal actions given the
  observed lateral ones (the sub-blocks ``g_x``, ``H_xx`` in the demo formula — exact for a
  Gaussian): for data whose lateral motion is not a MaxEnt choice under this reward (scripted
  lane changes in the simulator, lane keeping that the reward does not model).

* ``laplace="optimum"`` — expand at the optimum ``u*(α)`` (damped Newton from the demo)::

      log P ≈ R_α(u) − R_α(u*) + ½ log|−H(u*)| − (d/2) log 2π

Both are exact when ``R_α`` is a concave quadratic in ``u``.

Because ``R_α = R_0 + cos α R_i + sin α R_g``, the per-group gradients and Hessians are computed
once per window (:meth:`svo_infer.model.reward.RewardModel.derivatives`); any α is then a weighted
sum. ``log P(u | α)`` is an analytic function of α on the support wherever ``−H(α) ≻ 0``, so it
is represented per window by a Chebyshev interpolant (:class:`ChebyshevLogLik`, degree
:data:`DEFAULT_DEGREE` = 32 by default, error estimate reported): the samplers then evaluate
``log P`` and ``d log P / dα`` in O(degree) per window and α.

One protocol, one home
----------------------
Every consumer (``estimate``, ``track``, ``fit_reward``, ``marginal_log_likelihood``,
``fit_population``) describes the likelihood by one value, :class:`LikelihoodSpec` (reward,
expansion, scored actions, interpolation degree, optional temporal attention), and works with
objects of the :class:`WindowLikelihood` protocol: ``low, high`` (support [rad]), ``len``,
``log_prob(alpha)`` (direct, batched), ``interpolant()``, ``__call__`` (interpolated value and
derivative), ``regularised`` (N,) and ``diagnostics()``; ``subset``, ``scaled`` (likelihood
powers) and ``composite`` (sums over a track's windows) derive new likelihoods of the same
protocol (:class:`InterpolatedLikelihood`). :class:`LaplaceLikelihood` is the one that
computes; :func:`laplace_at_nodes` is its differentiable node evaluation, shared with reward
learning.

Where the law does not exist (``LikelihoodSpec(indefinite=...)``)
-----------------------------------------------------------------
``indefinite="restrict"`` (default): an α where ``−H(α)`` at the expansion point is not positive
definite — at the demonstration, or for the optimum expansion where Newton reaches no point
with ``−H(u*)`` positive definite or where the quadratic part of ``−H`` is not (``R_α`` then is
not bounded above) — has likelihood 0 (log-likelihood −inf). Such windows are *restricted*
(``restricted``, ``diagnostics()["restricted"]``); their support is found on a 257-point scan (65 at the optimum)
with every boundary bisected (:meth:`WindowLikelihood.support_intervals`,
:meth:`WindowLikelihood.support_report`: the share excluded and the outer bounds), their
interpolants are fitted to node values softly clipped :data:`_CLIP_DEPTH` nats below each part's
maximum (the Laplace log-likelihood falls to −inf at a support boundary) and masked outside the
support; subsets, powers and composites carry the support (a composite: the intersection). The
exact grid respects it (zero density); HMC, PaperHMC and NUTS refuse restricted windows with a
``ValueError``. A window whose law exists at no α of the support is an error.

``indefinite="floor"`` (the first release's rule, smooth in α, counted): a window whose ``−H(α)``
is not positive definite with margin ``REG_FLOOR`` at every interpolation node is regularised at
all α by a softplus floor on the eigenvalues of ``−H(α)``: ``λ ↦ ε + ε·softplus((λ − ε)/ε)`` with
``ε = REG_FLOOR`` (``≈ λ`` for ``λ ≫ ε``). Such windows are listed in
``diagnostics["regularised"]``; the likelihood is finite everywhere (but the law it stands for
does not exist where −H is indefinite).

Cost of the optimum expansion
-----------------------------
``_OptimumSolver`` solves all (node, window) elements of a block at once: the quadratic features
are an exact second-order expansion about the demonstration (known from the window's
derivatives), only the non-quadratic ones are re-evaluated per Newton step (their few local
components, no per-feature Hessian), the first step uses the demonstration's group derivatives,
and each step evaluates the derivatives at the full step's point (its Cholesky factor is reused
for the log-determinant). On HighD windows that is ≈ 2 feature evaluations and 3 Cholesky
factorisations per (node, window); measured ≈ 4.5× the demo expansion (docs/model.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from svo_infer.model.constraints import ConstraintRule
from svo_infer.model.reward import RewardDerivatives, RewardModel, trig_combine

__all__ = [
    "DEFAULT_DEGREE",
    "LikelihoodSpec",
    "NAMED_CONFIGURATIONS",
    "RationalityPrior",
    "LikelihoodParts",
    "WindowLikelihood",
    "LaplaceLikelihood",
    "InterpolatedLikelihood",
    "ChebyshevLogLik",
    "REG_FLOOR",
    "LAPLACE_MODES",
    "ACTION_SETS",
    "laplace_log_likelihood",
    "laplace_at_nodes",
    "demo_parts",
    "demo_parts_at_nodes",
    "select_actions",
    "eigenvalue_floor",
    "support_intervals",
    "INDEFINITE_RULES",
]

DEFAULT_DEGREE = 16  # starting Chebyshev degree of the per-window interpolant (refined to INTERP_TOL, docs/model.md)
MAX_DEGREE = 128  # windows whose interpolation error exceeds INTERP_TOL are refitted up to this degree
INTERP_TOL = 1e-3  # [nats] target interpolation error of a window's likelihood
LAPLACE_MODES = ("demo", "optimum")
SCORINGS = ("window", "first-action")
INDEFINITE_RULES = ("restrict", "floor")  # where −H(α) is not positive definite: zero likelihood, or the floor
_SUPPORT_SCAN = 257  # uniform α points scanned on windows with an excluded node (then bisection)
_SUPPORT_BISECT = 36  # bisection steps per support boundary
# the optimum expansion needs a Newton solve per scanned point: a coarser scan (0.073 rad on the
# default support) and boundaries to ~4e-9 rad (the scan was 80 % of `validate`'s time)
_SUPPORT_SCAN_OPTIMUM = 65
_SUPPORT_BISECT_OPTIMUM = 24
_CLIP_DEPTH = 30.0  # [nats] restricted windows: each part is clipped this far below its maximum
_CLIP_SOFT = 2.0  # [nats] softness of that clip (a softplus)
REG_FLOOR = 1e-2  # [1/(m/s^2)^2] eigenvalue floor of −H
# Which action entries are scored: all, or the conditional law of one axis given the other
# (u = [ax_0, ay_0, ax_1, ...]: even entries longitudinal, odd lateral).
ACTION_SETS = {"both": None, "longitudinal": 0, "lateral": 1}
_NODE_CHUNK = 128  # windows per block when evaluating the interpolation nodes
_MARGIN = 21.0  # a window is unregularised when λ_min(−H) > _MARGIN · REG_FLOOR at all nodes
_LOG2PI = math.log(2 * math.pi)


def eigenvalue_floor(lam: torch.Tensor) -> torch.Tensor:
    """The smooth regularisation rule for eigenvalues of −H: ``ε + ε softplus((λ − ε)/ε)``,
    ε = :data:`REG_FLOOR` (≈ λ for λ ≫ ε; never below ε)."""
    eps = REG_FLOOR
    return eps + eps * torch.nn.functional.softplus((lam - eps) / eps)



def _quad_logdet(A: torch.Tensor, g: torch.Tensor, regularise: torch.Tensor | None = None,
                 certified: torch.Tensor | None = None):
    """``gᵀA⁻¹g`` and ``log|A|`` for SPD-ish A (..., d, d), g (..., d).

    ``regularise`` (bool, broadcastable to A's batch shape) selects the elements computed with
    the softplus eigenvalue floor instead of a Cholesky factorisation.
    ``certified`` (bool, A's batch shape) marks elements already known to be PD with margin
    (e.g. by a Weyl bound); only the others get the shifted-Cholesky check.
    Returns (quad, logdet, ok) where ok is False where the Cholesky failed (not PD with margin).
    """
    d = A.shape[-1]
    eye = torch.eye(d, dtype=A.dtype)
    if certified is None:
        certified = torch.zeros(A.shape[:-2], dtype=torch.bool)
    ok = certified.clone()
    check = ~certified
    if check.any():
        _, info = torch.linalg.cholesky_ex(A[check] - _MARGIN * REG_FLOOR * eye)
        ok[check] = info == 0
    if regularise is not None:
        ok = ok & ~regularise
    quad = A.new_zeros(A.shape[:-2])
    logdet = A.new_zeros(A.shape[:-2])
    if ok.all():  # the common case: no boolean-index copies of the (…, d, d) stack
        L = torch.linalg.cholesky(A)
        z = torch.linalg.solve_triangular(L, g.unsqueeze(-1), upper=False)[..., 0]
        return z.pow(2).sum(-1), 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1), ok
    if ok.any():
        Aok = A[ok]
        L = torch.linalg.cholesky(Aok)
        z = torch.linalg.solve_triangular(L, g[ok].unsqueeze(-1), upper=False)[..., 0]
        quad[ok] = z.pow(2).sum(-1)
        logdet[ok] = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    bad = ~ok
    if bad.any():
        lam, V = torch.linalg.eigh(A[bad])
        lt = eigenvalue_floor(lam)
        proj = (V.transpose(-1, -2) @ g[bad].unsqueeze(-1))[..., 0]
        quad[bad] = (proj.pow(2) / lt).sum(-1)
        logdet[bad] = torch.log(lt).sum(-1)
    return quad, logdet, ok


def _restricted_quad_logdet(A: torch.Tensor, g: torch.Tensor, floor: torch.Tensor | None = None):
    """``gᵀA⁻¹g``, ``log|A|`` and pd for A (P, N, d, d), g (P, N, d) with ``indefinite="restrict"``:
    exact (Cholesky) wherever A is positive definite, the eigenvalue floor where it is not and
    on every element of the ``floor`` (N,) windows (the smooth extension an interpolant fits
    across the α where the law does not exist)."""
    L, info = torch.linalg.cholesky_ex(A)
    pd = info == 0
    use = pd if floor is None else pd & ~floor.expand(pd.shape)
    z = torch.linalg.solve_triangular(L, g.unsqueeze(-1), upper=False)[..., 0]
    quad = z.pow(2).sum(-1)
    logdet = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    if not bool(use.all()):
        lam, V = torch.linalg.eigh(A[~use])
        lt = eigenvalue_floor(lam)
        proj = (V.transpose(-1, -2) @ g[~use].unsqueeze(-1))[..., 0]
        quad[~use] = (proj.pow(2) / lt).sum(-1)
        logdet[~use] = torch.log(lt).sum(-1)
    return quad, logdet, pd


def _demo_at_nodes(groups, nodes: torch.Tensor):
    """−H(α_j) (P, N, d, d) and g(α_j) (P, N, d) at the demonstration for shared nodes (P,)."""
    _, grad, hess = groups
    N, _, d = grad.shape
    coef = torch.stack([torch.ones_like(nodes), torch.cos(nodes), torch.sin(nodes)], -1)  # (P, 3)
    A = -(coef @ hess.transpose(0, 1).reshape(3, N * d * d)).reshape(len(nodes), N, d, d)
    g = (coef @ grad.transpose(0, 1).reshape(3, N * d)).reshape(len(nodes), N, d)
    return A, g


def _floored_solve(A: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """``A⁻¹g`` for A (…, d, d) by Cholesky where A is PD with margin, else with the
    eigenvalue floor (batched eigh only for those: it is 10–20× slower than Cholesky)."""
    return (_floored_inverse(A) @ g[..., None])[..., 0]


def _floored_inverse(A: torch.Tensor) -> torch.Tensor:
    """``A⁻¹`` (…, d, d): Cholesky where PD with margin ``_MARGIN · REG_FLOOR``, the eigenvalue
    floor elsewhere."""
    d = A.shape[-1]
    eye = torch.eye(d, dtype=A.dtype)
    _, info = torch.linalg.cholesky_ex(A - _MARGIN * REG_FLOOR * eye)
    ok = info == 0
    out = torch.empty_like(A)
    if ok.any():
        out[ok] = torch.cholesky_inverse(torch.linalg.cholesky(A[ok]))
    if (~ok).any():
        lam, V = torch.linalg.eigh(A[~ok])
        out[~ok] = (V / eigenvalue_floor(lam)[..., None, :]) @ V.transpose(-1, -2)
    return out


def _weyl_lower_bound(hess_groups: torch.Tensor, nodes: torch.Tensor) -> torch.Tensor:
    """Lower bound (P, N) on λ_min(−H(α)) at the nodes, from the groups' extreme eigenvalues."""
    ev = torch.linalg.eigvalsh(-hess_groups)  # (N, 3, d)
    lo, hi = ev[..., 0], ev[..., -1]  # (N, 3)
    c, s_ = torch.cos(nodes)[:, None], torch.sin(nodes)[:, None]
    bound = lo[None, :, 0]
    bound = bound + torch.minimum(c * lo[None, :, 1], c * hi[None, :, 1])
    bound = bound + torch.minimum(s_ * lo[None, :, 2], s_ * hi[None, :, 2])
    return bound


def laplace_log_likelihood(groups, alpha: torch.Tensor, regularise=None, certified=None):
    """Demo-mode Laplace ``log P(u|α)`` for group terms at the demonstration.

    Parameters
    ----------
    groups : tuple (value (N, 3), grad (N, 3, d), hess (N, 3, d, d)) from
        :meth:`RewardDerivatives.groups`.
    alpha : (P, N) angles [rad].
    regularise : (N,) bool, windows to evaluate with the eigenvalue floor.
    certified : (P, N) bool, elements known to be PD with margin.

    Returns
    -------
    ll : (P, N); ok : (P, N) bool, True where −H(α) was PD with margin.
    """
    data, logdet, ok = demo_parts(groups, alpha, regularise, certified)
    d = groups[1].shape[-1]
    return data + 0.5 * logdet - 0.5 * d * _LOG2PI, ok


def demo_parts(groups, alpha: torch.Tensor, regularise=None, certified=None):
    """The two α-dependent parts of the demo-mode Laplace likelihood at alpha (P, N):
    the data term ``Q = −½ gᵀ(−H)⁻¹g`` (≤ 0) and ``L = log|−H|``, and ok (P, N)."""
    _, grad, hess = groups
    g = trig_combine(grad, alpha)  # (P, N, d)
    A = -trig_combine(hess, alpha)  # (P, N, d, d)
    reg = None if regularise is None else regularise.expand(alpha.shape)
    quad, logdet, ok = _quad_logdet(A, g, reg, certified)
    return -0.5 * quad, logdet, ok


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
            return self._mask(alpha, _clenshaw1(x, self.coeffs.T.contiguous()))
        if x.numel() <= _DIRECT_MAX and not x.requires_grad:
            # small batches (a few windows × chains, e.g. the steps of a sequential update): one
            # T_k(x) = cos(k arccos x) table instead of M sequential Clenshaw steps (12× fewer
            # kernel launches; agrees to ~1e-13); Clenshaw's fixed cost wins for large batches
            k = torch.arange(self.coeffs.shape[1], dtype=x.dtype)
            T = torch.cos(torch.acos(x)[..., None] * k)
            return self._mask(alpha, (T * self.coeffs).sum(-1), (T * self.dcoeffs).sum(-1) / half)
        ll, dll = _clenshaw2(x, self.coeffs.T.contiguous(), self.dcoeffs.T.contiguous())
        return self._mask(alpha, ll, dll / half)


class _LaplaceNodes(torch.autograd.Function):
    """Demo-mode Laplace ``−½ gᵀA⁻¹g + ½ log|A|`` at P shared nodes for N windows.

    Inputs: group gradients (N, 3, d), group Hessians (N, 3, d, d), coefficients (P, 3) =
    ``[1, cos α_j, sin α_j]``; ``A = −Σ_k coef_k H_k``, ``g = Σ_k coef_k g_k`` are formed by one
    matrix product. Elements whose ``A`` is not PD with margin ``_MARGIN · REG_FLOOR`` are
    returned as 0 with ``ok = False`` (the caller evaluates them on the eigenvalue floor).
    Hand-written backward: ∂/∂A = ½ (A⁻¹g gᵀA⁻¹ + A⁻¹), ∂/∂g = −A⁻¹g, contracted back onto the
    groups (autograd's Cholesky backward uses batched triangular solves ~50× slower on CPU).
    """

    @staticmethod
    def forward(ctx, grad3, hess3, coef, certified):
        N, _, d = grad3.shape
        P = coef.shape[0]
        A = -(coef @ hess3.reshape(N, 3, d * d)).reshape(N, P, d, d)  # (N, P, d, d)
        g = coef @ grad3  # (N, P, d)
        ok = certified.T.clone() if certified is not None else torch.zeros(N, P, dtype=torch.bool)
        check = ~ok
        if bool(check.any()):
            eye = torch.eye(d, dtype=A.dtype)
            _, info = torch.linalg.cholesky_ex(A[check] - _MARGIN * REG_FLOOR * eye)
            ok[check] = info == 0
        if not bool(ok.all()):
            eye = torch.eye(d, dtype=A.dtype)
            A = torch.where(ok[..., None, None], A, eye)
            g = torch.where(ok[..., None], g, torch.zeros_like(g))
        L = torch.linalg.cholesky(A)
        z = torch.cholesky_solve(g.unsqueeze(-1), L)[..., 0]
        ctx.save_for_backward(L, z, coef, ok)
        logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        ll = torch.where(ok, -0.5 * (g * z).sum(-1) + 0.5 * logdet, torch.zeros_like(logdet))
        ctx.mark_non_differentiable(ok)
        return ll.T, ok.T

    @staticmethod
    def backward(ctx, go, _gok):
        L, z, coef, ok = ctx.saved_tensors
        go = torch.where(ok, go.T, torch.zeros_like(go.T))  # (N, P)
        N, P, d = z.shape
        g_grad = g_hess = None
        if ctx.needs_input_grad[0]:
            g_grad = coef.T @ (-z * go[..., None])  # (N, 3, d)
        if ctx.needs_input_grad[1]:
            S = torch.cholesky_inverse(L)
            S.add_(z[..., :, None] * z[..., None, :])
            S.mul_(go[..., None, None])
            # ∂/∂H_k = −coef_k ∂/∂A with ∂/∂A = ½ S
            g_hess = (-0.5 * coef.T @ S.reshape(N, P, d * d)).reshape(N, 3, d, d)
        return g_grad, g_hess, None, None


def laplace_at_nodes(groups, nodes: torch.Tensor, certified: torch.Tensor | None = None,
                     regularise: torch.Tensor | None = None):
    """Demo-mode Laplace ``log P(u_n | α_j)`` at shared nodes, differentiable in the groups.

    The same value as :func:`laplace_log_likelihood` (same margin and eigenvalue-floor rule),
    for angles shared by every window, with a fast hand-written backward (used by reward
    learning and by :meth:`LaplaceLikelihood.interpolant`).

    Parameters
    ----------
    groups : tuple (value, grad (N, 3, d), hess (N, 3, d, d)) from :meth:`RewardDerivatives.groups`.
    nodes : (P,) angles [rad].
    certified : (P, N) bool, optional — elements known PD with margin (skip the check).
    regularise : (N,) bool, optional — windows evaluated with the eigenvalue floor at every node.

    Returns
    -------
    ll : (P, N) [nats]; ok : (P, N) bool, True where −H(α) was PD with margin (and the window
    not regularised).
    """
    _, grad, hess = groups
    d = grad.shape[-1]
    coef = torch.stack([torch.ones_like(nodes), torch.cos(nodes), torch.sin(nodes)], -1)
    ll, ok = _LaplaceNodes.apply(grad, hess, coef, certified)
    if regularise is not None:
        ok = ok & ~regularise[None, :]
    bad = ~ok
    if bool(bad.any()):
        j, n = torch.nonzero(bad, as_tuple=True)
        c = coef[j]  # (B, 3)
        A = -torch.einsum("bk,bkde->bde", c, hess[n])
        g = torch.einsum("bk,bkd->bd", c, grad[n])
        lam, V = torch.linalg.eigh(A)
        lt = eigenvalue_floor(lam)
        proj = (V.transpose(-1, -2) @ g.unsqueeze(-1))[..., 0]
        slow = -0.5 * (proj.pow(2) / lt).sum(-1) + 0.5 * torch.log(lt).sum(-1)
        ll = ll.index_put((j, n), slow)
    return ll - 0.5 * d * _LOG2PI, ok


def demo_parts_at_nodes(groups, nodes: torch.Tensor, certified=None, regularise=None):
    """:func:`demo_parts` at angles shared by every window (P,): Q, L, ok, each (P, N)
    (forward only; one matrix product forms every node's −H and g)."""
    _, grad, hess = groups
    N, _, d = grad.shape
    coef = torch.stack([torch.ones_like(nodes), torch.cos(nodes), torch.sin(nodes)], -1)  # (P, 3)
    A = -(coef @ hess.transpose(0, 1).reshape(3, N * d * d)).reshape(len(nodes), N, d, d)
    g = (coef @ grad.transpose(0, 1).reshape(3, N * d)).reshape(len(nodes), N, d)
    reg = None if regularise is None else regularise.expand(len(nodes), N)
    quad, logdet, ok = _quad_logdet(A, g, reg, certified)
    return -0.5 * quad, logdet, ok


def select_actions(groups, actions: str):
    """The group terms restricted to the scored action entries (``actions`` in
    :data:`ACTION_SETS`): for one axis, the sub-blocks ``g_x``, ``H_xx`` (the conditional law
    of that axis given the other, exact for a Gaussian)."""
    if actions not in ACTION_SETS:
        raise ValueError(f"actions must be one of {tuple(ACTION_SETS)}, found {actions!r}")
    sel = ACTION_SETS[actions]
    if sel is None:
        return groups
    value, grad, hess = groups
    idx = torch.arange(sel, grad.shape[-1], 2)
    return value, grad[..., idx], hess[..., idx[:, None], idx[None, :]]


# ---------------------------------------------------------------------------- rationality
@dataclass(frozen=True)
class RationalityPrior:
    r"""Gamma(shape, rate) prior on the rationality β > 0 of ``R = β (R_0 + cos α R_i + sin α R_g)``.

    With the Laplace likelihood ``log P(u | α, β) = β Q(α) + (d/2) log β + ½ L(α) − (d/2) log 2π``
    (:class:`LikelihoodParts`) the β integral is closed form,

    .. math:: \log \int P(u|α,β)\,p(β)\,dβ = \log Γ(a + d/2) − \log Γ(a) + a \log b
              − (a + d/2) \log(b − Q(α)) + ½ L(α) − (d/2) \log 2π,

    and ``β | α, u ~ Gamma(a + d/2, b − Q(α))``. The default Gamma(2, 2) has mean 1 (the paper's
    fixed β) and a 95 % interval of about [0.12, 2.8]: weakly informative over a factor of ten
    in driver noise. ``β`` multiplies every weight, so it is the overall scale of the weight
    vector θ in polar form: α its direction in the (R_i, R_g) plane, β its length.
    """

    shape: float = 2.0
    rate: float = 2.0

    def __post_init__(self):
        if not (float(self.shape) > 0 and float(self.rate) > 0):
            raise ValueError(f"RationalityPrior: shape and rate must be > 0, found {self.shape}, {self.rate}")

    def marginal(self, data: torch.Tensor, logdet: torch.Tensor, dof: torch.Tensor) -> torch.Tensor:
        """β-marginal log-likelihood from the parts (broadcasting). The data term Q ≤ 0 by
        construction; an interpolant can overshoot above 0 next to a clipped support boundary, so
        it is clamped there (b − Q must stay > 0)."""
        data = data.clamp(max=0.0)
        a, b = float(self.shape), float(self.rate)
        ad = a + 0.5 * dof
        return (torch.lgamma(ad) - math.lgamma(a) + a * math.log(b) - ad * torch.log(b - data)
                + 0.5 * logdet - 0.5 * dof * _LOG2PI)

    def conditional(self, data: torch.Tensor, dof: torch.Tensor):
        """(shape, rate) of the Gamma law of β given α (through its data term Q(α) ≤ 0)."""
        return float(self.shape) + 0.5 * dof, float(self.rate) - data.clamp(max=0.0)

    def to_dict(self) -> dict:
        return {"shape": float(self.shape), "rate": float(self.rate)}


# ---------------------------------------------------------------------------- specification
NAMED_CONFIGURATIONS = ("default", "paper", "social")


@dataclass(frozen=True)
class LikelihoodSpec:
    """What a likelihood is, as one value that travels through every entry point.

    The defaults are the model in which α is the social angle and nothing else (issue "SVO that
    means SVO", docs/model.md): the response reward, Laplace at the optimum, β inferred,
    first-action scoring with constrained actions censored, α restricted to where the MaxEnt law
    exists. :meth:`paper` is the paper's model, kept to reproduce its numbers.

    Parameters
    ----------
    reward : RewardModel, optional
        Feature weights and discount (default :meth:`RewardModel.response`: R_g is the braking
        the ego's plan imposes on its followers, keeping a gap to the car ahead is R_i). A reward
        read from a file (``RewardModel.load``) brings its own feature set.
    laplace : {"optimum", "demo"}
        Where log Z is Laplace-expanded (module docstring). The optimum (default) is the accurate
        one (against importance sampling on HighD windows, response reward, d = 28: ≤ 0.02 nats;
        the demo errs by up to 0.11 there and by up to 44 nats on merge windows, docs/model.md);
        it costs ≈ 2–3× the demo's likelihood build at the default degree.
    actions : {"both", "longitudinal", "lateral"}
        Which action entries are scored (one axis: its conditional law given the other).
    degree : int
        Starting Chebyshev degree of the per-window interpolants (:data:`DEFAULT_DEGREE`); each
        window is refined by doubling until its estimated error is ≤ :data:`INTERP_TOL` nats
        (up to :data:`MAX_DEGREE`; ``estimate`` warns where that fails).
    newton_steps : int
        Newton iterations of the optimum expansion.
    attention : TemporalAttention, optional
        Per-step weights w_t of the reward (``attention.step_weights(windows)``).
    rationality : RationalityPrior or None
        The prior of the rationality β (``R = β R_α``), inferred jointly with α (default
        :class:`RationalityPrior` Gamma(2, 2)): the α-likelihood is the β-marginal and
        posteriors carry β draws. None fixes β = 1 (the paper).
    scoring : {"first-action", "window"}
        ``"first-action"`` (default): drivers re-plan — the recorded action at a window's first
        step is the first action of a plan made there, scored by the first-action marginal of
        the window's Laplace Gaussian, so stride-1 windows along a track count every action
        exactly once (no overlap weights). ``"window"``: the likelihood of all of a window's
        actions (the paper; a single window's posterior then uses all its 14 steps).
    censor : ConstraintRule, None or "auto"
        Leave out of the likelihood the windows whose first recorded action sits at a physical
        or safety bound (:mod:`svo_infer.model.constraints`): their likelihood power is 0, they are
        counted in ``censored``. Needs ``scoring="first-action"`` (one action per window).
        ``"auto"`` (default): :class:`ConstraintRule` with first-action scoring, None with
        window scoring.
    indefinite : {"restrict", "floor"}
        What happens at α where −H(α) (at the demonstration, or at the optimum u*(α)) is not
        positive definite, i.e. where the MaxEnt law does not exist. ``"restrict"`` (default):
        such α have likelihood 0 (log-likelihood −inf); the window's support is restricted to
        where the law exists and reported (:meth:`WindowLikelihood.support_intervals`, the
        ``support_*`` summary columns). Only the exact grid sampler accepts restricted windows;
        HMC/NUTS refuse them. ``"floor"``: the first release's rule — a finite likelihood
        everywhere, from the smooth eigenvalue floor (:func:`eigenvalue_floor`) on every α of a
        window whose −H is not positive definite with margin somewhere (listed as
        ``regularised``).

    Examples
    --------
    >>> spec = LikelihoodSpec(actions="longitudinal")          # the default model, one axis   # doctest: +SKIP
    >>> svo.estimate(wins, likelihood=spec, sampler="grid")                                 # doctest: +SKIP
    >>> svo.estimate(wins, likelihood=LikelihoodSpec.paper())  # the paper's model           # doctest: +SKIP
    """

    reward: RewardModel | None = None
    laplace: str = "optimum"
    actions: str = "both"
    degree: int = DEFAULT_DEGREE
    newton_steps: int = 20
    attention: object = None
    rationality: RationalityPrior | None = field(default_factory=lambda: RationalityPrior())
    scoring: str = "first-action"
    censor: object = "auto"
    indefinite: str = "restrict"

    @classmethod
    def paper(cls, **changes) -> LikelihoodSpec:
        """The paper's model, kept to reproduce its numbers: the paper's reward (R_g the ego's own
        margins to frozen neighbours), the demonstration expansion, β = 1, whole-window scoring,
        no censoring, and the first release's eigenvalue floor where −H is indefinite. What it
        gets wrong is measured side by side in docs/model.md ("The default model and the paper's").
        ``changes`` override fields, e.g. ``reward=RewardModel.load(...)`` (its feature set is
        then the file's)."""
        kw = dict(reward=RewardModel.paper(), laplace="demo", rationality=None, scoring="window", censor=None,
                  indefinite="floor")
        kw.update(changes)
        return cls(**kw)

    @classmethod
    def social(cls, **changes) -> LikelihoodSpec:
        """The default model, spelled out (issue "SVO that means SVO"): the response reward
        (R_g: the braking the ego's plan imposes on followers; keeping a gap is R_i), the
        optimum expansion, the rationality β inferred (:class:`RationalityPrior` Gamma(2, 2)),
        first-action scoring (drivers re-plan), actions at a safety or physical bound censored
        (:class:`~svo_infer.model.constraints.ConstraintRule`), and α restricted to where the MaxEnt
        law exists. Equal to ``LikelihoodSpec()``; ``changes`` override fields (e.g.
        ``actions="longitudinal"``)."""
        return cls(**changes)

    @classmethod
    def named(cls, name: str, **changes) -> LikelihoodSpec:
        """A named configuration: ``"default"`` (the class defaults), ``"paper"`` or ``"social"``
        (the defaults spelled out, with the default reward even where ``changes`` name none)."""
        if name not in NAMED_CONFIGURATIONS:
            raise ValueError(f"LikelihoodSpec: unknown configuration {name!r}; known: {NAMED_CONFIGURATIONS}")
        return cls(**changes) if name == "default" else getattr(cls, name)(**changes)

    def __post_init__(self):
        if self.reward is None:
            object.__setattr__(self, "reward", RewardModel.response())
        if isinstance(self.censor, str):
            if self.censor != "auto":
                raise ValueError(f"censor must be a ConstraintRule, None or 'auto', found {self.censor!r}")
            object.__setattr__(self, "censor", ConstraintRule() if self.scoring == "first-action" else None)
        if not isinstance(self.reward, RewardModel):
            raise TypeError(f"LikelihoodSpec: reward must be a RewardModel, found {type(self.reward).__name__}")
        if self.laplace not in LAPLACE_MODES:
            raise ValueError(f"laplace must be one of {LAPLACE_MODES}, found {self.laplace!r}")
        if self.actions not in ACTION_SETS:
            raise ValueError(f"actions must be one of {tuple(ACTION_SETS)}, found {self.actions!r}")
        if self.scoring not in SCORINGS:
            raise ValueError(f"scoring must be one of {SCORINGS}, found {self.scoring!r}")
        if self.indefinite not in INDEFINITE_RULES:
            raise ValueError(f"indefinite must be one of {INDEFINITE_RULES}, found {self.indefinite!r}")
        if self.censor is not None and self.scoring != "first-action":
            raise ValueError("censor= leaves out single recorded actions: it needs scoring='first-action' (with "
                             "window scoring a censored step would sit inside other windows' plans)")
        if int(self.degree) < 4:
            raise ValueError(f"degree must be ≥ 4, found {self.degree}")
        if int(self.newton_steps) < 1:
            raise ValueError(f"newton_steps must be ≥ 1, found {self.newton_steps}")
        if self.rationality is not None and not isinstance(self.rationality, RationalityPrior):
            raise TypeError(f"LikelihoodSpec: rationality must be a RationalityPrior or None, found "
                            f"{type(self.rationality).__name__}")

    def replace(self, **changes) -> LikelihoodSpec:
        """A copy with some fields changed (``dataclasses.replace``); changing ``scoring``
        without giving ``censor`` re-applies the ``"auto"`` censoring rule."""
        if "scoring" in changes and "censor" not in changes:
            changes["censor"] = "auto"
        return replace(self, **changes)

    def step_weights(self, windows):
        """(N, T) per-step weights of the attention, or None."""
        if self.attention is None:
            return None
        with torch.no_grad():
            return self.attention.step_weights(windows)

    def build(self, windows, low: float = -math.pi / 2, high: float = math.pi, step_weights=None,
              derivatives: RewardDerivatives | None = None) -> LaplaceLikelihood:
        """The :class:`LaplaceLikelihood` of these windows on [low, high] [rad]."""
        sw = step_weights if step_weights is not None else self.step_weights(windows)
        return LaplaceLikelihood(windows, self.reward, laplace=self.laplace, low=low, high=high,
                                 degree=self.degree, step_weights=sw, derivatives=derivatives,
                                 newton_steps=self.newton_steps, actions=self.actions,
                                 rationality=self.rationality, scoring=self.scoring, censor=self.censor,
                                 indefinite=self.indefinite)

    def to_dict(self) -> dict:
        """JSON-serialisable description (batch manifests, NetCDF attrs)."""
        return {"reward": self.reward.to_dict(), "laplace": self.laplace, "actions": self.actions,
                "degree": int(self.degree), "newton_steps": int(self.newton_steps),
                "attention": None if self.attention is None else self.attention.state_json(),
                "rationality": None if self.rationality is None else self.rationality.to_dict(),
                "scoring": self.scoring,
                "censor": None if self.censor is None else self.censor.to_dict(),
                "indefinite": self.indefinite}


def as_spec(likelihood=None, reward: RewardModel | None = None, where: str = "") -> LikelihoodSpec:
    """Normalise the ``likelihood=`` / ``reward=`` arguments of an entry point to a spec.

    ``likelihood`` None (defaults, with ``reward``) or a :class:`LikelihoodSpec`; giving a
    ``reward`` that differs from the spec's is an error.
    """
    pre = f"{where}: " if where else ""
    if likelihood is None:
        return LikelihoodSpec(reward=reward)
    if not isinstance(likelihood, LikelihoodSpec):
        raise TypeError(f"{pre}likelihood must be a LikelihoodSpec, found {type(likelihood).__name__}")
    if reward is not None and reward is not likelihood.reward:
        raise ValueError(f"{pre}give the reward either as reward= or inside likelihood=LikelihoodSpec(reward=...), "
                         f"not both")
    return likelihood


# ---------------------------------------------------------------------------- parts
def _pad(f: ChebyshevLogLik, degree: int) -> ChebyshevLogLik:
    """The same interpolants as a coefficient table of ``degree`` (zeros above their own)."""
    extra = degree + 1 - f.coeffs.shape[1]
    if extra <= 0:
        return f
    z = f.coeffs.new_zeros(f.coeffs.shape[0], extra)
    return ChebyshevLogLik(torch.cat([f.coeffs, z], 1), torch.cat([f.dcoeffs, z], 1), f.low, f.high, f.error.clone(),
                           f.support)


def _full_support(n: int, J: int, low: float, high: float) -> torch.Tensor:
    """A support table (n, J, 2) holding the whole [low, high] (first interval; NaN padding)."""
    sup = torch.full((n, J, 2), math.nan, dtype=torch.float64)
    sup[:, 0, 0], sup[:, 0, 1] = low, high
    return sup


def _intersect(a: list, b: list) -> list:
    """Intersection of two sorted lists of disjoint closed intervals [(lo, hi), ...]."""
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if lo <= hi:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def support_intervals(support: torch.Tensor | None, n: int, low: float, high: float) -> list:
    """Per window, the list of intervals [(lo, hi), ...] [rad] of a support table (None: the
    whole [low, high] for each of the n windows)."""
    if support is None:
        return [[(float(low), float(high))] for _ in range(n)]
    out = []
    for row in support.tolist():
        out.append([(lo, hi) for lo, hi in row if not (math.isnan(lo) or math.isnan(hi))])
    return out


def _support_table(intervals: list, low: float, high: float) -> torch.Tensor | None:
    """Inverse of :func:`support_intervals` (None when every window has the whole support)."""
    if all(len(iv) == 1 and iv[0][0] <= low and iv[0][1] >= high for iv in intervals):
        return None
    J = max(1, max(len(iv) for iv in intervals))
    sup = torch.full((len(intervals), J, 2), math.nan, dtype=torch.float64)
    for n, iv in enumerate(intervals):
        for j, (lo, hi) in enumerate(iv):
            sup[n, j, 0], sup[n, j, 1] = lo, hi
    return sup


def _restricted_rows(support: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """(n,) bool: rows of a support table (n, J, 2) that do not span the whole [low, high] (a row
    of an unrestricted window is the one interval [low, high], then NaN)."""
    whole = torch.isnan(support[:, 1:, 0]).all(1) & (support[:, 0, 0] <= low) & (support[:, 0, 1] >= high)
    return ~whole


def _composite_support(c: ChebyshevLogLik, sequences) -> torch.Tensor | None:
    """The support of every prefix sum (``composite``): the intersection of its windows' supports."""
    if c.support is None:
        return None
    per = support_intervals(c.support, len(c), c.low, c.high)
    rows = []
    for seq in sequences:
        acc = None
        for j in np.asarray(seq, dtype=np.int64):
            acc = per[j] if acc is None else _intersect(acc, per[j])
            rows.append(acc)
    return _support_table(rows, c.low, c.high)


def _composite_table(table: torch.Tensor, sequences, lam: float) -> torch.Tensor:
    """Prefix sums ``Σ_{j≤k} λ^{k−j} t_{s_j}`` along each sequence (rows of table (N, ...))."""
    rows = []
    for seq in sequences:
        seq = torch.as_tensor(np.array(seq, dtype=np.int64))
        t = table[seq]
        acc = t.clone()
        for k in range(1, len(seq)):
            acc[k] = lam * acc[k - 1] + t[k]
        rows.append(acc)
    return torch.cat(rows)


@dataclass
class LikelihoodParts:
    """The α-dependent parts of a Laplace likelihood, per window, as Chebyshev interpolants:

    ``log P(u | α, β) = β Q(α) + (dof/2) log β + ½ L(α) − (dof/2) log 2π``

    data : Q(α) ≤ 0, the data term (demo: ``−½ gᵀ(−H)⁻¹g``; optimum: ``R(u) − R(u*(α))``) [nats]
    logdet : L(α) = ``log|−H(α)|`` (the normaliser's α-dependence)
    dof : (N,) number of scored action entries (times any likelihood power)

    Every operation on likelihoods (subsets, powers, sums along a track) is linear in the parts.
    """

    data: ChebyshevLogLik
    logdet: ChebyshevLogLik
    dof: torch.Tensor

    def __len__(self):
        return len(self.data)

    def subset(self, idx) -> LikelihoodParts:
        return LikelihoodParts(self.data[idx], self.logdet[idx], self.dof[idx])

    def scaled(self, w) -> LikelihoodParts:
        w = torch.as_tensor(w, dtype=torch.float64)
        return LikelihoodParts(self.data.scaled(w), self.logdet.scaled(w), self.dof * w)

    def composite(self, sequences, lam: float) -> LikelihoodParts:
        def comp(c: ChebyshevLogLik) -> ChebyshevLogLik:
            return ChebyshevLogLik(_composite_table(c.coeffs, sequences, lam),
                                   _composite_table(c.dcoeffs, sequences, lam), c.low, c.high,
                                   _composite_table(c.error, sequences, lam), _composite_support(c, sequences))

        return LikelihoodParts(comp(self.data), comp(self.logdet), _composite_table(self.dof, sequences, lam))

    @property
    def support(self) -> torch.Tensor | None:
        """(N, J, 2) support table (see :class:`ChebyshevLogLik`) or None (no restriction)."""
        return self.data.support

    def value(self, alpha: torch.Tensor, rationality: RationalityPrior | None = None,
              masked: bool = True) -> torch.Tensor:
        """log-likelihood at alpha (..., N): β = 1, or the β-marginal under ``rationality``;
        ``masked=False`` ignores the support (the smooth extension the interpolants fit)."""
        data, logdet = self.data, self.logdet
        if not masked:
            data, logdet = data.with_support(None), logdet.with_support(None)
        q = data(alpha, with_grad=False)
        ld = logdet(alpha, with_grad=False)
        if rationality is None:
            return q + 0.5 * ld - 0.5 * self.dof * _LOG2PI
        return rationality.marginal(q, ld, self.dof)


# ---------------------------------------------------------------------------- protocol
class WindowLikelihood:
    """The likelihood protocol: per-window ``log P(u_n | α)`` on the support [low, high].

    Subclasses provide :meth:`parts` and set ``low, high, laplace, degree, rationality`` and
    ``regularised`` ((N,) bool, windows evaluated with the eigenvalue floor). The α-likelihood
    (β = 1, or β integrated out under ``rationality``) is interpolated from the parts.
    """

    low: float
    high: float
    laplace: str
    degree: int
    rationality: RationalityPrior | None = None
    regularised: torch.Tensor
    _interp: ChebyshevLogLik | None = None

    def __len__(self) -> int:
        return len(self.parts())

    def parts(self) -> LikelihoodParts:  # pragma: no cover - abstract
        raise NotImplementedError

    def interpolant(self) -> ChebyshevLogLik:
        """The per-window Chebyshev interpolant of the α-likelihood (built once, cached)."""
        if self._interp is None:
            p = self.parts()

            def fit(idx, degree):
                part = p.subset(idx)
                nodes = ChebyshevLogLik.nodes(self.low, self.high, degree)
                vals = part.value(nodes[:, None].expand(-1, len(part)), self.rationality, masked=False)  # (P, n)
                return ChebyshevLogLik.fit(vals.T.contiguous(), self.low, self.high)

            # each window at its own parts' degree (the last nonzero coefficient; tables are padded to
            # the batch's largest), so that a window's interpolant does not depend on the others
            nz = (p.data.coeffs != 0) | (p.logdet.coeffs != 0)
            own = torch.where(nz.any(1), nz.shape[1] - 1 - nz.flip(1).int().argmax(1), 0).clamp(min=4)
            zeros = p.data.coeffs.new_zeros(len(p), 5)
            interp = ChebyshevLogLik(zeros, zeros.clone(), self.low, self.high, zeros[:, 0].clone())

            def put(idx, d):
                nonlocal interp
                g = fit(idx, d)
                interp = _pad(interp, max(d, interp.coeffs.shape[1] - 1))
                g = _pad(g, interp.coeffs.shape[1] - 1)
                interp.coeffs[idx], interp.dcoeffs[idx], interp.error[idx] = g.coeffs, g.dcoeffs, g.error

            for d in torch.unique(own).tolist():
                put(torch.nonzero(own == d)[:, 0], d)
            # the β-marginal is a smooth but nonlinear map of the parts: a window whose own error exceeds
            # INTERP_TOL / 10 is refitted at twice its degree, per window; the parts' interpolants are
            # cheap to evaluate anywhere
            todo = torch.nonzero(interp.error > 0.1 * INTERP_TOL)[:, 0] if self.rationality is not None else []
            while len(todo):
                deg = torch.minimum(2 * own[todo], torch.tensor(MAX_DEGREE))
                keep = deg > own[todo]
                todo, deg = todo[keep], deg[keep]
                for d in torch.unique(deg).tolist():
                    put(todo[deg == d], d)
                own[todo] = deg
                todo = todo[interp.error[todo] > 0.1 * INTERP_TOL]
            # the error of the parts' interpolants carries over (the marginal is smooth in them)
            interp.error = interp.error + p.data.error + 0.5 * p.logdet.error
            self._interp = interp.with_support(p.support)
        return self._interp

    def __call__(self, alpha: torch.Tensor, with_grad: bool = True):
        """Interpolated ``log P`` (and ``d/dα``) at alpha (..., N) [rad]."""
        return self.interpolant()(alpha, with_grad)

    def log_prob(self, alpha: torch.Tensor) -> torch.Tensor:
        """``log P`` at alpha (P, N) or (N,) [rad] (the interpolant unless overridden)."""
        return self.interpolant()(torch.as_tensor(alpha, dtype=torch.float64), with_grad=False)

    def beta_conditional(self, alpha: torch.Tensor):
        """(shape, rate) of β | α, u (Gamma) at alpha (..., N); needs ``rationality``."""
        if self.rationality is None:
            raise ValueError("beta_conditional: this likelihood fixes β = 1 (no rationality prior)")
        p = self.parts()
        return self.rationality.conditional(p.data(alpha, with_grad=False), p.dof)

    def support_intervals(self) -> list:
        """Per window, the intervals [(lo, hi), ...] [rad] of [low, high] where the law exists
        (−H(α) positive definite at the expansion point); the whole [low, high] unless
        ``indefinite="restrict"`` found α where it does not."""
        p = self.parts()
        return support_intervals(p.support, len(p), self.low, self.high)

    def support_report(self) -> dict:
        """Per-window support columns (N,) arrays: ``support_excluded`` (the fraction of
        [low, high] where the law does not exist, so the likelihood is 0), ``support_low``,
        ``support_high`` (the outermost bounds of the support [rad]) and
        ``support_intervals`` (the number of intervals it has)."""
        p = self.parts()
        if p.support is None:  # the common case: no window restricted
            n = len(p)
            return {"support_excluded": np.zeros(n), "support_low": np.full(n, self.low),
                    "support_high": np.full(n, self.high), "support_intervals": np.ones(n, dtype=np.int64)}
        iv = self.support_intervals()
        width = self.high - self.low
        return {
            "support_excluded": np.array([1.0 - sum(b - a for a, b in w) / width for w in iv]).clip(0.0, 1.0),
            "support_low": np.array([w[0][0] if w else np.nan for w in iv]),
            "support_high": np.array([w[-1][1] if w else np.nan for w in iv]),
            "support_intervals": np.array([len(w) for w in iv], dtype=np.int64),
        }

    @property
    def restricted(self) -> torch.Tensor:
        """(N,) bool: windows whose support is not the whole [low, high]."""
        sup = self.parts().support
        if sup is None:
            return torch.zeros(len(self), dtype=torch.bool)
        return torch.as_tensor(self.support_report()["support_excluded"] > 0)

    def diagnostics(self) -> dict:
        """Regularised and support-restricted windows and the largest interpolation error [nats]."""
        interp = self.interpolant()
        restricted = self.restricted
        return {
            "regularised": np.flatnonzero(self.regularised.numpy()).tolist(),
            "n_regularised": int(self.regularised.sum()),
            "restricted": np.flatnonzero(restricted.numpy()).tolist(),
            "n_restricted": int(restricted.sum()),
            "max_interp_error": float(interp.error.max()) if len(interp) else 0.0,
        }

    def _derived(self, parts: LikelihoodParts, regularised) -> InterpolatedLikelihood:
        return InterpolatedLikelihood(parts, self.laplace, self.degree, regularised, self.rationality)

    def subset(self, idx) -> InterpolatedLikelihood:
        """The likelihoods of windows ``idx``."""
        idx = torch.as_tensor(np.asarray(idx, dtype=np.int64))
        return self._derived(self.parts().subset(idx), self.regularised[idx])

    def scaled(self, power) -> InterpolatedLikelihood:
        """Each window's likelihood raised to ``power`` (N,) (composite-likelihood weights)."""
        return self._derived(self.parts().scaled(power), self.regularised)

    def composite(self, sequences, lam: float = 1.0) -> InterpolatedLikelihood:
        """``Σ_{j≤k} λ^{k−j} log L_{s_j}`` for every prefix k of every sequence of window indices.

        One row per entry of the concatenated sequences, in that order; a row is regularised
        when any window of its prefix is. With a rationality prior the windows of a prefix share
        one β (a driver's noise level), integrated out in closed form.
        """
        reg = _composite_table(self.regularised.double(), sequences, 1.0) > 0
        return self._derived(self.parts().composite(sequences, lam), reg)


class InterpolatedLikelihood(WindowLikelihood):
    """A likelihood given by its parts' interpolants (a subset, power or composite of another
    likelihood's; see :meth:`WindowLikelihood.composite`). A bare :class:`ChebyshevLogLik` of
    log-likelihood values is accepted too (as a data term with no log-determinant)."""

    def __init__(self, parts, laplace: str = "demo", degree: int | None = None,
                 regularised: torch.Tensor | None = None, rationality: RationalityPrior | None = None):
        if isinstance(parts, ChebyshevLogLik):
            zero = ChebyshevLogLik(torch.zeros_like(parts.coeffs), torch.zeros_like(parts.dcoeffs), parts.low,
                                   parts.high, torch.zeros_like(parts.error))
            parts = LikelihoodParts(parts, zero, torch.zeros(len(parts), dtype=torch.float64))
        self._parts = parts
        self.low, self.high = parts.data.low, parts.data.high
        self.laplace = laplace
        self.degree = int(degree if degree is not None else parts.data.coeffs.shape[1] - 1)
        self.rationality = rationality
        n = len(parts)
        self.regularised = (torch.zeros(n, dtype=torch.bool) if regularised is None
                            else torch.as_tensor(regularised, dtype=torch.bool))
        self._interp = None

    def parts(self) -> LikelihoodParts:
        return self._parts


_OPT_BLOCK = 2048  # (α, window) elements per block of the optimum expansion's Newton solve
_NEWTON_TOL = 1e-9  # [m/s²] Newton stops once every entry of its step is below this


class _OptimumSolver:
    """Damped Newton for ``u*(α) = argmax_u R_α(u)`` of many (α, window) elements at once.

    ``R_α = R_q + R_nl``: the quadratic features (``Feature.quadratic``) are an exact
    second-order expansion about the demonstration from the derivatives a window already has
    (value, gradient and Hessian of each group), so a Newton step re-evaluates only the
    non-quadratic features (:meth:`RewardModel.combined_at` over their few local components;
    no per-feature Hessian is formed, one matrix product maps the local Hessians of a whole
    block to u). The first step uses the demonstration's group derivatives (no evaluation).
    Steps solve ``(−H) s = g`` over the scored entries by Cholesky (the eigenvalue floor only
    where −H is not positive definite) with backtracking on R (the largest of 1, ½, …, 2⁻⁸ that
    does not lower it); an element stops when every entry of its step is below
    :data:`_NEWTON_TOL` — that step is taken, and −H and its Cholesky factor are those of the
    point it starts from (an O(1e-9) difference) — or after ``steps`` iterations.
    """

    def __init__(self, windows, reward: RewardModel, derivs: RewardDerivatives, theta, entries, groups,
                 step_weights, steps: int):
        self.reward, self.entries, self.steps = reward, entries, int(steps)
        self.u_demo = windows.flat_actions()
        self.ctx = reward.context(windows, self.u_demo.dtype)
        self.c, self.M = reward.local_map(windows)
        T = self.M.shape[0]
        disc = reward.step_discount(T, self.u_demo.dtype, step_weights)
        self.disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        quad = torch.tensor([f.quadratic for f in reward.features])
        self.nonlinear = torch.nonzero(~quad)[:, 0].tolist()
        self.groups_of = torch.tensor([f.group for f in reward.features])
        self.theta = theta
        _, qg, qh = derivs.groups(theta * quad.to(theta.dtype))  # the quadratic part about the demo
        self.qg = qg
        self.nl_value = derivs.value[:, self.nonlinear]  # (N, F_nl) the non-quadratic features at the demo
        d = qh.shape[-1]
        self.qh_shared = bool((qh == qh[:1]).all())  # no step weights: one Hessian for every window
        self.qh = qh[0].reshape(3, d * d) if self.qh_shared else qh.reshape(len(windows), 3, d * d)
        self.d = d
        _, self.demo_grad, demo_hess = groups  # at the demo, on the scored entries
        k = demo_hess.shape[-1]
        self.demo_hess = demo_hess.reshape(len(windows), 3, k * k)
        # neighbour slots used per window (present slots come first): blocks are trimmed to their maximum
        present = self.ctx.mask.amax(1) > 0  # (N, K)
        K = present.shape[-1]
        self.slots = torch.where(present, torch.arange(1, K + 1), torch.zeros((), dtype=torch.long)).amax(-1)

    def _nl(self, u, nidx, fw, ctx, derivatives=True):
        return self.reward.combined_at(ctx, self.c[nidx], self.M, u, fw, self.disc[nidx], self.nonlinear,
                                       derivatives)

    def solve(self, alpha: torch.Tensor, win: torch.Tensor) -> dict:
        """Newton from the demonstration for the elements (window ``win[i]``, angle ``alpha[i, j]``):
        alpha (Nb, P) [rad], win (Nb,) window indices; elements are flattened window-major
        (element ``i·P + j``).

        Returns a dict of per-element tensors: ``u`` (B, d) the optimum; ``q`` (B,) =
        R(u_demo) − R(u*) ≤ 0; ``A`` (B, k, k) = −H(u*) on the k scored entries; ``L`` (B, k, k)
        its Cholesky factor (identity where it is not positive definite); ``pd`` (B,) −H(u*)
        positive definite, Newton converged and the quadratic part of −H positive definite (R_α
        bounded above, so that the law exists); ``converged`` (B,).
        """
        e = self.entries
        Nb, P = alpha.shape
        B = Nb * P
        k = len(e)
        nidx = win.repeat_interleave(P)
        coef3 = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)  # (Nb, P, 3)
        coef = coef3.reshape(B, 3)
        fw = self.theta[None, :] * coef[:, self.groups_of]  # (B, F)
        ud = self.u_demo[nidx]
        gq0 = torch.bmm(coef3, self.qg[win]).reshape(B, -1)  # ∇R_q at the demo
        if self.qh_shared:  # −∇²R_q (constant)
            Aq = -(coef @ self.qh).reshape(B, self.d, self.d)
        else:
            Aq = -torch.bmm(coef3, self.qh[win]).reshape(B, self.d, self.d)
        kmax = int(self.slots[nidx].max()) if B else 0  # neighbour slots any of these windows uses
        ctx = self.ctx.take(nidx, kmax)

        def rq(s, Aq_, gq_):  # R_q(demo + s) − R_q(demo), exact
            return (gq_ * s).sum(-1) - 0.5 * (s * (Aq_ @ s[..., None])[..., 0]).sum(-1)

        rnl_demo = (fw[:, self.nonlinear] * self.nl_value[nidx]).sum(-1)
        full = k == self.d
        # the active elements' state, compacted as elements converge: index, u, R(u), and −H, ∇R
        # on the scored entries at u; converged elements are written to the outputs
        act = torch.arange(B)
        u_a, r_a = ud.clone(), rnl_demo.clone()
        A_a = -torch.bmm(coef3, self.demo_hess[win]).reshape(B, k, k)
        g_a = torch.bmm(coef3, self.demo_grad[win]).reshape(B, k)
        ud_a, Aq_a, gq_a, fw_a, n_a, ctx_a = ud, Aq, gq0, fw, nidx, ctx
        u_out, r_out = ud.clone(), rnl_demo.clone()
        A_out = torch.empty(B, k, k, dtype=ud.dtype)
        L_out = torch.empty(B, k, k, dtype=ud.dtype)
        pd = torch.zeros(B, dtype=torch.bool)
        converged = torch.zeros(B, dtype=torch.bool)
        for it in range(self.steps + 1):
            L, info = torch.linalg.cholesky_ex(A_a)
            ok = info == 0
            step_e = _chol_solve(L, g_a)
            if not bool(ok.all()):
                step_e[~ok] = _floored_step(A_a[~ok], g_a[~ok])
            moving = step_e.abs().max(-1).values >= _NEWTON_TOL
            if it == self.steps:  # out of iterations: report where it stands, not converged
                moving = torch.zeros_like(moving)
            else:
                # converged: the last step (< _NEWTON_TOL) is taken, −H is kept from where it was
                # just evaluated and factorised (R changes by O(step²), −H by O(step))
                stop = ~moving
                converged[act[stop]] = True
                if full:
                    u_a[stop] += step_e[stop]
                else:
                    u_a[stop.nonzero()[:, 0][:, None], e[None, :]] += step_e[stop]
            if not bool(moving.all()):
                stop = ~moving
                done = act[stop]
                u_out[done], r_out[done], A_out[done], L_out[done] = u_a[stop], r_a[stop], A_a[stop], L[stop]
                pd[done] = ok[stop]
                act, step_e = act[moving], step_e[moving]
                if len(act) == 0:
                    break
                u_a, r_a, ud_a, Aq_a, gq_a = u_a[moving], r_a[moving], ud_a[moving], Aq_a[moving], gq_a[moving]
                fw_a, n_a, ctx_a = fw_a[moving], n_a[moving], ctx_a.take(moving)
            if full:
                step = step_e
            else:
                step = torch.zeros_like(u_a)
                step[:, e] = step_e
            uc = u_a + step
            vc, gc, Hc = self._nl(uc, n_a, fw_a, ctx_a)
            r_c = rq(uc - ud_a, Aq_a, gq_a) + vc
            worse = torch.nonzero(r_c < r_a - 1e-12)[:, 0]
            if len(worse):  # backtracking: the largest of ½, ¼, … (7 more halvings) that does not lower R
                t = torch.full((len(worse),), 0.5, dtype=ud.dtype)
                sub = ctx_a.take(worse)
                uw, stw, rw = u_a[worse], step[worse], r_a[worse]
                udw, Aqw, gqw, nw, fww = ud_a[worse], Aq_a[worse], gq_a[worse], n_a[worse], fw_a[worse]
                for _ls in range(7):
                    ut = uw + t[:, None] * stw
                    better = rq(ut - udw, Aqw, gqw) + self._nl(ut, nw, fww, sub, False)[0] >= rw - 1e-12
                    if better.all():
                        break
                    t = torch.where(better, t, 0.5 * t)
                ut = uw + t[:, None] * stw
                v2, g2, H2 = self._nl(ut, nw, fww, sub)
                uc[worse], vc[worse], gc[worse], Hc[worse] = ut, v2, g2, H2
                r_c[worse] = rq(ut - udw, Aqw, gqw) + v2
            u_a, r_a = uc, r_c
            A_full = Aq_a - Hc
            g_full = gq_a - (Aq_a @ (uc - ud_a)[..., None])[..., 0] + gc
            A_a = A_full if full else A_full[:, e][:, :, e]
            g_a = g_full if full else g_full[:, e]
        eye = torch.eye(k, dtype=ud.dtype)
        L_out = torch.where(pd[:, None, None], L_out, eye)
        # the law exists only where R_α is bounded above: the quadratic part (which the bounded,
        # decaying non-quadratic features cannot outweigh far from the demonstration) must be
        # concave too — else a local maximum Newton may find is not a normalisable mode
        if self.qh_shared:
            vals, inv = torch.unique(alpha.reshape(-1), return_inverse=True)
            cu = torch.stack([torch.ones_like(vals), torch.cos(vals), torch.sin(vals)], -1)
            Aqu = -(cu @ self.qh).reshape(-1, self.d, self.d)
            q_pd = (torch.linalg.cholesky_ex(Aqu[:, e][:, :, e] if not full else Aqu)[1] == 0)[inv]
        else:
            q_pd = torch.linalg.cholesky_ex(Aq[:, e][:, :, e] if not full else Aq)[1] == 0
        return {"u": u_out, "q": rnl_demo - r_out, "A": A_out, "L": L_out, "pd": pd & converged & q_pd,
                "converged": converged, "bounded": q_pd}


def _chol_solve(L: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """``A⁻¹g`` (…, d) from the Cholesky factor L (…, d, d) of A: two triangular solves (several
    times faster than ``torch.cholesky_solve`` for batches of small systems on CPU)."""
    z = torch.linalg.solve_triangular(L, g[..., None], upper=False)
    return torch.linalg.solve_triangular(L.transpose(-1, -2), z, upper=True)[..., 0]


def _floored_step(A: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """``Ã⁻¹g`` (…, d) with Ã the eigenvalue-floored A (…, d, d) (a Newton step where −H is not
    positive definite)."""
    lam, V = torch.linalg.eigh(A)
    return (V @ ((V.transpose(-1, -2) @ g[..., None])[..., 0] / eigenvalue_floor(lam))[..., None])[..., 0]


class LaplaceLikelihood(WindowLikelihood):
    """``log P(u_n | α)`` for N windows under a reward model (Laplace-approximated log Z).

    Usually built by :meth:`LikelihoodSpec.build`.

    Parameters
    ----------
    windows : Windows
    reward : RewardModel, optional (default weights)
    laplace : "demo" | "optimum"
    low, high : float, support of α [rad] for the interpolant
    degree : int, Chebyshev degree of the interpolants (:data:`DEFAULT_DEGREE`)
    step_weights : (N, T) optional per-step weights
    derivatives : RewardDerivatives, optional, precomputed at the demonstration
    newton_steps : int, Newton iterations of the optimum expansion
    actions : "both" | "longitudinal" | "lateral", the scored action entries (one axis: its
        conditional law given the other; at the optimum, the conditional optimum)
    rationality : RationalityPrior, optional; β integrated out (None: β = 1)
    scoring : "window" | "first-action" (see :class:`LikelihoodSpec`)
    censor : ConstraintRule, optional (see :class:`LikelihoodSpec`); ``censored`` (N,) bool and
        ``censor_reasons`` hold what it found
    indefinite : "restrict" | "floor" (see :class:`LikelihoodSpec`). With ``"restrict"``,
        ``regularised`` lists the windows with α where −H(α) is not positive definite: their
        interpolants are fitted to the eigenvalue-floored values (a smooth extension across the
        excluded α) and masked outside the support, found on a 257-point scan of [low, high]
        with each boundary bisected to ~1e-12 rad (65 points and ~4e-9 rad at the optimum;
        :meth:`support_intervals`).
    """

    def __init__(self, windows, reward: RewardModel | None = None, laplace: str = "demo",
                 low: float = -math.pi / 2, high: float = math.pi, degree: int = DEFAULT_DEGREE,
                 step_weights=None, derivatives: RewardDerivatives | None = None,
                 newton_steps: int = 20, actions: str = "both", rationality: RationalityPrior | None = None,
                 scoring: str = "window", censor=None, indefinite: str = "restrict"):
        spec = LikelihoodSpec(reward=reward, laplace=laplace, actions=actions, degree=degree,
                              newton_steps=newton_steps, rationality=rationality,
                              scoring=scoring, censor=censor, indefinite=indefinite)  # validates the options
        if not high > low:
            raise ValueError(f"support must have low < high, found [{low}, {high}]")
        self.spec = spec
        self.windows = windows
        self.reward = spec.reward
        self.laplace = laplace
        self.rationality = rationality
        self.scoring = scoring
        self.indefinite = indefinite
        self.censor = censor
        self.low, self.high, self.degree = float(low), float(high), int(degree)
        self.step_weights = step_weights
        self.newton_steps = int(newton_steps)
        self.actions = actions
        self.derivs = derivatives or self.reward.derivatives(windows, step_weights=step_weights)
        self.theta = self.reward.weight_vector()
        self.groups = select_actions(self.derivs.groups(self.theta), actions)
        full_d = self.derivs.grad.shape[-1]
        sel = ACTION_SETS[actions]
        self._entries = torch.arange(full_d) if sel is None else torch.arange(sel, full_d, 2)
        self._parts: LikelihoodParts | None = None
        self._interp = None
        self.regularised = torch.zeros(len(windows), dtype=torch.bool)
        self.newton_failures = 0
        self.censor_reasons = {} if censor is None else censor.flags(windows)
        self.censored = self.censor_reasons.get("censored", torch.zeros(len(windows), dtype=torch.bool))

    def __len__(self) -> int:
        return len(self.windows)

    @property
    def d(self) -> int:
        """Number of action entries a window's plan has in the scored set (28 for both, 14 for
        one axis)."""
        return self.groups[1].shape[-1]

    @property
    def dof(self) -> int:
        """Scored entries per window: ``d`` (window scoring) or the first action's (2 or 1)."""
        if self.scoring == "window":
            return self.d
        return 2 if self.actions == "both" else 1

    # ----------------------------------------------------------------- direct
    def direct_parts(self, alpha: torch.Tensor):
        """Q(α), L(α) (P, N) evaluated directly (no interpolation) at alpha (P, N) [rad] (the
        values the interpolants fit: floored on ``regularised`` windows; unmasked)."""
        q, ld, _ = self._eval(alpha, self.regularised)
        return q, ld

    def _eval(self, alpha: torch.Tensor, floor: torch.Tensor | None = None):
        """Q, L and pd (P, N) at alpha (P, N): pd is True where −H(α) at the expansion point is
        positive definite (and, at the optimum, Newton converged). ``floor`` (N,) bool: windows
        evaluated with the eigenvalue floor at every α. With ``indefinite="floor"`` the previous
        rule applies (the floor also on elements that are not positive definite with margin)."""
        old = self.indefinite == "floor"
        if self.laplace == "optimum":
            return self._optimum_parts(alpha, floor)
        _, grad, hess = self.groups
        g = trig_combine(grad, alpha)
        A = -trig_combine(hess, alpha)
        if self.scoring == "window":
            if old:
                quad, logdet, ok = _quad_logdet(A, g, None if floor is None else floor.expand(alpha.shape))
                return -0.5 * quad, logdet, ok
            quad, logdet, pd = _restricted_quad_logdet(A, g, floor)
            return -0.5 * quad, logdet, pd
        # the plan's Gaussian at the demonstration: mean u + A⁻¹g, covariance A⁻¹
        if old:
            q, ld = self._first_action_parts(A, -torch.linalg.solve(A, g[..., None])[..., 0])
            return q, ld, torch.ones_like(q, dtype=torch.bool)
        return self._first_action_restricted(A, g, None, floor)

    def _first_action_parts(self, A: torch.Tensor, resid: torch.Tensor):
        """Q, L of the first action's marginal: resid (…, d) = observed − plan mean, A (…, d, d)
        the plan's precision (−H) on the scored entries."""
        k = self.dof
        S = _floored_inverse(A)[..., :k, :k]
        r = resid[..., :k]
        L = torch.linalg.cholesky(S)
        z = torch.linalg.solve_triangular(L, r[..., None], upper=False)[..., 0]
        return -0.5 * z.pow(2).sum(-1), -2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)

    def _first_action_restricted(self, A, g, resid, floor):
        """First-action parts with ``indefinite="restrict"``: Cholesky where −H is positive
        definite (exact; the marginal covariance from the factor), the floor elsewhere and on
        ``floor`` windows. ``g`` (…, d): the plan's mean is u + A⁻¹g (demo); or ``resid`` given."""
        k = self.dof
        L, info = torch.linalg.cholesky_ex(A)
        pd = info == 0
        use = pd if floor is None else pd & ~floor.expand(pd.shape)
        if resid is None:
            resid = torch.zeros_like(g)
            resid[use] = -_chol_solve(L[use], g[use])
            if (~use).any():
                resid[~use] = -_floored_step(A[~use], g[~use])
        S = torch.empty(*A.shape[:-2], k, k, dtype=A.dtype)
        if use.any():
            eye = torch.eye(A.shape[-1], dtype=A.dtype)[:, :k].expand(int(use.sum()), -1, -1)
            W = torch.linalg.solve_triangular(L[use], eye, upper=False)  # L⁻¹ E_k
            S[use] = W.transpose(-1, -2) @ W  # [A⁻¹]_{:k, :k}
        if (~use).any():
            lam, V = torch.linalg.eigh(A[~use])
            S[~use] = ((V / eigenvalue_floor(lam)[..., None, :]) @ V.transpose(-1, -2))[..., :k, :k]
        Ls = torch.linalg.cholesky(S)
        z = torch.linalg.solve_triangular(Ls, resid[..., :k, None], upper=False)[..., 0]
        return -0.5 * z.pow(2).sum(-1), -2 * torch.log(torch.diagonal(Ls, dim1=-2, dim2=-1)).sum(-1), pd

    def log_prob(self, alpha: torch.Tensor) -> torch.Tensor:
        """Direct (non-interpolated) ``log P`` at alpha (P, N) or (N,) [rad]; −inf outside the
        support (``indefinite="restrict"``)."""
        alpha = torch.as_tensor(alpha, dtype=torch.float64)
        squeeze = alpha.dim() == 1
        alpha = alpha[None] if squeeze else alpha
        parts = self.parts()  # the regularised windows and the support are known once the parts are
        q, ld = self.direct_parts(alpha)
        dof = torch.full((alpha.shape[-1],), float(self.dof), dtype=torch.float64)
        if self.rationality is None:
            ll = q + 0.5 * ld - 0.5 * dof * _LOG2PI
        else:
            ll = self.rationality.marginal(q, ld, dof)
        ll = torch.where(self.censored, torch.zeros_like(ll), ll)  # censored: likelihood power 0
        ll = parts.data._mask(alpha, ll)
        return ll[0] if squeeze else ll

    def diagnostics(self) -> dict:
        """Regularised and censored windows and the largest interpolation error [nats]."""
        out = super().diagnostics()
        out["censored"] = np.flatnonzero(self.censored.numpy()).tolist()
        out["n_censored"] = int(self.censored.sum())
        out["n_newton_failures"] = int(self.newton_failures)  # (α, window) solves that did not converge
        return out

    def _solver(self) -> _OptimumSolver:
        if getattr(self, "_opt_solver", None) is None:
            self._opt_solver = _OptimumSolver(self.windows, self.reward, self.derivs, self.theta, self._entries,
                                              self.groups, self.step_weights, self.newton_steps)
        return self._opt_solver

    def _optimum_parts(self, alpha, floor=None):
        """Optimum expansion at alpha (P, N): Q = R(u) − R(u*(α)) and L = log|−H(u*)| (window
        scoring) or the first action's marginal parts, and pd (P, N), False where Newton did not
        reach a point with −H(u*) positive definite (the law's Laplace approximation does not
        exist there). Newton runs over the scored entries (the conditional optimum given the
        others, for one axis); see :class:`_OptimumSolver`. ``floor`` (N,): windows evaluated
        with the eigenvalue floor; ``"auto"``: those with an element not positive definite.

        Windows are solved in blocks of about :data:`_OPT_BLOCK` (α, window) elements, ordered
        by the number of neighbour slots they use (each block's context is trimmed to its
        maximum)."""
        P, N = alpha.shape
        solver = self._solver()
        order = torch.argsort(solver.slots, stable=True)
        q_all, ld_all = torch.empty(N, P, dtype=torch.float64), torch.empty(N, P, dtype=torch.float64)
        ok_all = torch.empty(N, P, dtype=torch.bool)
        at = alpha.T
        per = max(1, _OPT_BLOCK // P)
        old = self.indefinite == "floor"
        for j in range(0, N, per):
            win = order[j:j + per]
            res = solver.solve(at[win].contiguous(), win)
            n = win.repeat_interleave(P)
            A, L, pd = res["A"], res["L"], res["pd"]
            self.newton_failures += int((~res["converged"] & res["bounded"]).sum())
            if isinstance(floor, str):  # "auto": the floor on every α of a window with an indefinite one
                fl = (~pd.reshape(-1, P)).any(1).repeat_interleave(P)
            else:
                fl = None if floor is None else floor[n]
            resid = (solver.u_demo[n] - res["u"])[:, self._entries]
            if old:
                if self.scoring == "first-action":
                    q, ld = self._first_action_parts(A, resid)
                else:
                    _, ld, _ = _quad_logdet(A, A.new_zeros(A.shape[:-1]), fl)
                    q = res["q"]
            elif self.scoring == "first-action":
                q, ld, _ = self._first_action_restricted(A, None, resid, fl)
            else:
                q = res["q"]
                use = pd if fl is None else pd & ~fl
                ld = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
                if not bool(use.all()):
                    lam = torch.linalg.eigvalsh(A[~use])
                    ld[~use] = torch.log(eigenvalue_floor(lam)).sum(-1)
            q_all[win], ld_all[win], ok_all[win] = q.reshape(-1, P), ld.reshape(-1, P), pd.reshape(-1, P)
        return q_all.T, ld_all.T, ok_all.T

    def _pd_at(self, alpha: torch.Tensor, win: torch.Tensor) -> torch.Tensor:
        """(M, G) bool: −H positive definite at the expansion point for window ``win[i]`` (M,)
        at the angles alpha (M, G) [rad]."""
        if self.laplace == "optimum":
            out = torch.empty(alpha.shape, dtype=torch.bool)
            per = max(1, _OPT_BLOCK // alpha.shape[1])
            for j in range(0, len(win), per):
                res = self._solver().solve(alpha[j:j + per].contiguous(), win[j:j + per])
                out[j:j + per] = res["pd"].reshape(-1, alpha.shape[1])
            return out
        _, _, hess = self.groups
        coef = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)  # (M, G, 3)
        k = hess.shape[-1]
        A = -torch.bmm(coef, hess[win].reshape(len(win), 3, k * k)).reshape(*alpha.shape, k, k)
        return torch.linalg.cholesky_ex(A)[1] == 0

    def _find_support(self, idx: torch.Tensor) -> list:
        """Support intervals of windows ``idx``: a :data:`_SUPPORT_SCAN`-point scan of
        [low, high], each change of status bisected :data:`_SUPPORT_BISECT` times (a gap
        narrower than the scan's spacing, 0.018 rad on the default support, can be missed); at
        the optimum :data:`_SUPPORT_SCAN_OPTIMUM` points (0.073 rad) and
        :data:`_SUPPORT_BISECT_OPTIMUM` bisection steps (to ~4e-9 rad)."""
        optimum = self.laplace == "optimum"
        G = _SUPPORT_SCAN_OPTIMUM if optimum else _SUPPORT_SCAN
        grid = torch.linspace(self.low, self.high, G, dtype=torch.float64)
        pd = self._pd_at(grid.expand(len(idx), G).contiguous(), idx)  # (M, G)
        m, j = torch.nonzero(pd[:, 1:] != pd[:, :-1], as_tuple=True)  # a boundary in (grid[j], grid[j+1])
        lo, hi = grid[j].clone(), grid[j + 1].clone()
        left_pd = pd[m, j]
        for _ in range(_SUPPORT_BISECT_OPTIMUM if optimum else _SUPPORT_BISECT):
            if len(m) == 0:
                break
            mid = 0.5 * (lo + hi)
            ok = self._pd_at(mid[:, None], idx[m])[:, 0]
            same = ok == left_pd
            lo, hi = torch.where(same, mid, lo), torch.where(same, hi, mid)
        edge = torch.where(left_pd, lo, hi)  # the last point known to be inside the support
        bounds = {}
        for mm, jj, e in zip(m.tolist(), j.tolist(), edge.tolist(), strict=True):
            bounds[mm, jj] = e
        out = []
        for r in range(len(idx)):
            ivs, start = [], None
            for g in range(G):
                if pd[r, g] and start is None:
                    start = self.low if g == 0 else bounds[r, g - 1]
                if start is not None and (g == G - 1 or not pd[r, g + 1]):
                    ivs.append((float(start), float(self.high if g == G - 1 else bounds[r, g])))
                    start = None
            out.append(ivs)
        return out

    # ----------------------------------------------------------------- parts
    def _node_values(self, nodes: torch.Tensor):
        """Q, L (P, N) at shared nodes (P,) and, with ``indefinite="floor"``, the regularised
        windows (N,) (evaluated with the eigenvalue floor at every node: those where −H is not
        positive definite with margin at some node); with ``"restrict"``, pd (P, N) instead:
        where −H is positive definite (the values elsewhere are not used)."""
        alpha = nodes[:, None].expand(-1, len(self.windows))
        old = self.indefinite == "floor"
        with torch.no_grad():
            if self.laplace == "demo" and self.scoring == "window":
                cert = _weyl_lower_bound(self.groups[2], nodes) > _MARGIN * REG_FLOOR if old else None
                qs, lds, bads = [], [], []
                for j in range(0, len(self.windows), _NODE_CHUNK):  # cache-sized blocks of windows
                    sl = slice(j, j + _NODE_CHUNK)
                    grp = tuple(t[sl] for t in self.groups)
                    if old:
                        q_j, ld_j, ok_j = demo_parts_at_nodes(grp, nodes, certified=cert[:, sl])
                        bad_j = ~ok_j.all(0)
                        if bad_j.any():  # smooth in α: the floor at every node of such a window
                            q_j, ld_j, _ = demo_parts_at_nodes(grp, nodes, certified=cert[:, sl], regularise=bad_j)
                    else:
                        A, g = _demo_at_nodes(grp, nodes)
                        quad, ld_j, bad_j = _restricted_quad_logdet(A, g, None)  # bad_j: pd (P, n)
                        q_j = -0.5 * quad
                    qs.append(q_j)
                    lds.append(ld_j)
                    bads.append(bad_j)
                return torch.cat(qs, 1), torch.cat(lds, 1), torch.cat(bads, -1 if not old else 0)
            if old:
                ok = torch.ones(len(self.windows), dtype=torch.bool)
                for j in range(0, len(self.windows), _NODE_CHUNK):  # margin at the demonstration
                    sl = slice(j, j + _NODE_CHUNK)
                    A0, _ = _demo_at_nodes(tuple(t[sl] for t in self.groups), nodes)
                    _, info = torch.linalg.cholesky_ex(A0 - _MARGIN * REG_FLOOR * torch.eye(A0.shape[-1],
                                                                                          dtype=A0.dtype))
                    ok[sl] = (info == 0).all(0)
                self.regularised = ~ok
                q, ld, _ = self._eval(alpha, self.regularised)
                return q, ld, self.regularised
            return self._eval(alpha, None)

    def _sub(self, idx, degree: int) -> LaplaceLikelihood:
        """The likelihood of windows ``idx`` at another interpolation degree (same derivatives)."""
        sw = None if self.step_weights is None else self.step_weights[idx]
        return LaplaceLikelihood(self.windows[idx], self.reward, laplace=self.laplace, low=self.low, high=self.high,
                                 degree=degree, step_weights=sw, derivatives=self.derivs[idx],
                                 newton_steps=self.newton_steps, actions=self.actions,
                                 rationality=self.rationality, scoring=self.scoring, indefinite=self.indefinite)

    def _fill(self, q, ld, nodes, support):
        """Node values of restricted windows (columns of q, ld (P, n); their support table
        (n, J, 2)) made fit for a polynomial: outside the support −inf, then each part softly
        clipped at :data:`_CLIP_DEPTH` nats below its maximum over the support (softness
        :data:`_CLIP_SOFT`). Near a support boundary the Laplace log-likelihood falls to −inf
        (log|−H| → −∞, and at the demonstration gᵀ(−H)⁻¹g has a pole); the clip keeps the
        interpolant smooth and exact wherever a part is within ~_CLIP_DEPTH − 10 nats of its
        maximum, and the mask makes it −inf outside the support."""
        chk = ChebyshevLogLik(q.new_zeros(q.shape[1], 1), q.new_zeros(q.shape[1], 1), self.low, self.high,
                              q.new_zeros(q.shape[1]), support)
        inside = chk.inside(nodes[:, None].expand(-1, q.shape[1]))  # (P, n)
        out = []
        for v in (q, ld):
            v = torch.where(inside, v, torch.full_like(v, -math.inf))
            m = v.max(0).values - _CLIP_DEPTH
            out.append(m + _CLIP_SOFT * torch.nn.functional.softplus((v - m) / _CLIP_SOFT))
        return out

    def parts(self) -> LikelihoodParts:
        """The per-window interpolants of Q(α) and L(α) (built once, cached).

        The degree adapts per window: windows whose estimated interpolation error exceeds
        :data:`INTERP_TOL` nats at ``degree`` are refitted at twice the degree, up to
        :data:`MAX_DEGREE` (``degree_used`` (N,) records it; coefficient tables are padded with
        zeros to the largest degree used). With ``"restrict"`` the refinement reuses the nodes
        already evaluated (Chebyshev–Lobatto nodes of degree 2M contain those of degree M) and
        evaluates only the M new ones; a window whose law fails at a new node gets its support
        found then. With ``indefinite="restrict"``, windows with a node
        where −H is not positive definite are ``restricted``: their support is found
        (:meth:`_find_support`), both interpolants are fitted to clipped values (:meth:`_fill`)
        and masked outside it; a window whose support is empty (the law exists at no α of
        [low, high]) is an error."""
        if self._parts is None:
            restrict = self.indefinite == "restrict"
            nodes = ChebyshevLogLik.nodes(self.low, self.high, self.degree)
            q, ld, flag = self._node_values(nodes)
            q_raw, ld_raw = q, ld  # (restricted windows' columns are replaced by filled copies below)
            support = None
            per = None
            if restrict:
                self.regularised = torch.zeros(len(self.windows), dtype=torch.bool)  # no floor is used
                bad = ~flag.all(0)
                if bad.any():
                    idx = torch.nonzero(bad)[:, 0]
                    found = self._find_support(idx)
                    empty = [int(i) for i, iv in zip(idx.tolist(), found, strict=True) if not iv]
                    if empty:
                        ids = self.windows.ids()
                        raise ValueError(
                            f"{len(empty)} window(s) have −H(α) positive definite at no α of [{self.low:.4g}, "
                            f"{self.high:.4g}] ({self.laplace} expansion): the MaxEnt law of their actions does not "
                            f"exist under this reward: {', '.join(ids[i] for i in empty[:8])}. Check the reward's "
                            f"weights (the effort weight keeps the law proper), or use "
                            f"LikelihoodSpec(indefinite='floor')")
                    per = [[(self.low, self.high)] for _ in range(len(self.windows))]
                    for i, iv in zip(idx.tolist(), found, strict=True):
                        per[i] = iv
                    support = _support_table(per, self.low, self.high)
                    if support is not None:
                        q, ld = q.clone(), ld.clone()
                        q[:, idx], ld[:, idx] = self._fill(q[:, idx], ld[:, idx], nodes, support[idx])
            else:
                self.regularised = flag
            fq = ChebyshevLogLik.fit(q.T.contiguous(), self.low, self.high)
            fl = ChebyshevLogLik.fit(ld.T.contiguous(), self.low, self.high)
            self.degree_used = torch.full((len(self.windows),), self.degree, dtype=torch.long)
            deg = self.degree
            todo = torch.nonzero(fq.error + 0.5 * fl.error > INTERP_TOL)[:, 0]
            qn, ldn = q_raw[:, todo], ld_raw[:, todo]  # raw node values of the windows still being refined
            while len(todo) and 2 * deg <= MAX_DEGREE:
                sub = self._sub(todo.numpy(), 2 * deg)
                if restrict:
                    # Chebyshev–Lobatto nodes nest: those of degree 2M are the M + 1 of degree M
                    # (even indices) and M new ones (odd indices); only the new ones are evaluated.
                    new_nodes = ChebyshevLogLik.nodes(self.low, self.high, 2 * deg)[1::2]
                    q_new, ld_new, pd_new = sub._node_values(new_nodes)
                    q2 = qn.new_empty(2 * deg + 1, len(todo))
                    ld2 = q2.clone()
                    q2[0::2], q2[1::2], ld2[0::2], ld2[1::2] = qn, q_new, ldn, ld_new
                    newly = ~pd_new.all(0)  # the law fails at a new node: find these windows' support
                    if support is not None:
                        newly &= ~_restricted_rows(support[todo], self.low, self.high)
                    if newly.any():
                        per = per or [[(self.low, self.high)] for _ in range(len(self.windows))]
                        for i, iv in zip(todo[newly].tolist(), self._find_support(todo[newly]), strict=True):
                            per[i] = iv
                        support = _support_table(per, self.low, self.high)
                else:
                    q2, ld2, flag2 = sub._node_values(ChebyshevLogLik.nodes(self.low, self.high, 2 * deg))
                    self.regularised[todo] = flag2
                deg = 2 * deg
                qn, ldn = q2, ld2
                if support is not None:
                    q2, ld2 = self._fill(q2, ld2, ChebyshevLogLik.nodes(self.low, self.high, deg), support[todo])
                gq = ChebyshevLogLik.fit(q2.T.contiguous(), self.low, self.high)
                gl = ChebyshevLogLik.fit(ld2.T.contiguous(), self.low, self.high)
                fq, fl = (_pad(f, deg) for f in (fq, fl))
                for f, g in ((fq, gq), (fl, gl)):
                    f.coeffs[todo], f.dcoeffs[todo], f.error[todo] = g.coeffs, g.dcoeffs, g.error
                self.degree_used[todo] = deg
                keep = (gq.error + 0.5 * gl.error) > INTERP_TOL
                todo, qn, ldn = todo[keep], qn[:, keep], ldn[:, keep]
            if support is not None:
                fq, fl = fq.with_support(support), fl.with_support(support)
            parts = LikelihoodParts(fq, fl, torch.full((len(self.windows),), float(self.dof), dtype=torch.float64))
            if self.censored.any():  # constrained actions carry no evidence about the preference
                parts = parts.scaled((~self.censored).double())
            self._parts = parts
        return self._parts
