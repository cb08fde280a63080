r"""Per-driver nuisance parameters of the speed-tracking term, integrated out of the likelihood.

The speed-tracking feature ``−θ_s ((vx − v_des) / SIGMA_V)²`` (:class:`~svo_infer.model.reward.Speed`,
in R_i) carries two tastes of the driver that the estimator cannot know: the desired speed
``v_des`` [m/s] and how much the driver cares about reaching it against comfort (the
*progress* multiplier κ of θ_s). Assumed wrongly, both are absorbed by α: a driver slower or
less eager than assumed reads as prosocial or martyr-like, confidently. They are nuisance
parameters ``ν = (δv, δκ)`` (offsets from the assumed ``v_des`` and from κ = 1), integrated out.

Both shift the reward's gradient linearly, ``g(ν) = g + G ν`` with
``G = cos α · θ_s · [∂∇φ_s/∂v_des, ∇φ_s(u)]`` (exact for δv, whose Hessian does not move; for
δκ the change of the curvature θ_s δκ ∇²φ_s is left out: first order). Under the Laplace law the
plan's mode moves by ``J ν``, ``J = (−H)⁻¹ G``, so the scored residual is ``r − J₁ ν`` and the
data term becomes

.. math:: Q(α, ν) = Q(α) + bᵀν − ½ νᵀ a ν, \qquad a = J₁ᵀ P J₁, \quad b = J₁ᵀ P r,

with ``P`` the precision of the scored entries (first-action scoring: the inverse of the first
action's marginal covariance; window scoring: ``−H``). With the conjugate prior
``ν ~ N(0, Σ/β)`` (Σ = diag(σ_v², σ_κ²); the normal-gamma pairing with the rationality β, so a
noisier driver's tastes are less certain too) the ν integral is closed form,

.. math:: β Q'(α) + ½ L'(α), \qquad Q' = Q + ½ bᵀ(a + Σ^{-1})^{-1} b, \qquad
          L' = L − \log|I + Σ a|,

and the β integral of :class:`~svo_infer.model.likelihood.RationalityPrior` applies to Q' as
before. ``ν | α, β, u ~ N((a + Σ⁻¹)⁻¹ b, (a + Σ⁻¹)⁻¹ / β)``. Along a track the driver keeps one
ν: the a and b of its windows add (:meth:`NuisanceParts.composite`), Q and L add as before, and
Q', L' are formed from the sums. ``T = −2βQ'`` is χ²(dof) under the ν-marginal (Woodbury), so
the posterior predictive checks apply unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from svo_infer.model.likelihood.interpolant import ChebyshevLogLik, evaluate_many

__all__ = ["NuisancePrior", "NuisanceParts", "NUISANCE_NAMES", "nuisance_terms", "integrate_stats",
           "psd_cholesky"]

#: The nuisance parameters, in the order of the ν axis.
NUISANCE_NAMES = ("desired_speed", "progress")


@dataclass(frozen=True)
class NuisancePrior:
    """Prior sds of the per-driver nuisance parameters of the speed-tracking term.

    desired_speed : float or None
        σ_v [m/s] of the driver's desired speed around the windows' assumed ``desired_speed``
        (default 3: traffic spreads desired speeds by 2–4 m/s around the flow). None: assumed.
    progress : float or None
        σ_κ of the multiplier κ of the speed-tracking weight around 1 (the driver's taste for
        progress against comfort; default 0.5: a factor of two either way within 2σ). None: κ = 1.

    Both scale with ``1/β`` (conjugate to the rationality prior, see the module docstring).
    """

    desired_speed: float | None = 3.0
    progress: float | None = 0.5

    def __post_init__(self):
        for name in NUISANCE_NAMES:
            v = getattr(self, name)
            if v is not None and not (math.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"NuisancePrior: {name} must be a positive sd or None, found {v!r}")
        if self.desired_speed is None and self.progress is None:
            raise ValueError("NuisancePrior: give at least one of desired_speed, progress (or use "
                             "LikelihoodSpec(nuisance=None) to assume both)")

    @property
    def names(self) -> tuple[str, ...]:
        """The integrated parameters, in ν order."""
        return tuple(n for n in NUISANCE_NAMES if getattr(self, n) is not None)

    @property
    def variances(self) -> torch.Tensor:
        """(m,) prior variances diag(Σ) (per unit β)."""
        return torch.tensor([float(getattr(self, n)) ** 2 for n in self.names], dtype=torch.float64)

    def to_dict(self) -> dict:
        return {n: None if getattr(self, n) is None else float(getattr(self, n)) for n in NUISANCE_NAMES}


def nuisance_terms(A: torch.Tensor, G: torch.Tensor, resid: torch.Tensor, first: int | None,
                   chol: tuple | None = None) -> torch.Tensor:
    """The per-element nuisance statistics ``[a (upper triangle, row-major), b]`` (B, E).

    A : (B, k, k) −H on the scored entries (positive definite where used; a floored solve elsewhere)
    G : (B, k, m) ∂g/∂ν on the scored entries
    resid : (B, k) observed − mode on the scored entries
    first : the number of first-action entries scored, or None (window scoring: P = A)
    chol : optional ``(L, ok)``, A's Cholesky factor (B, k, k) and where it succeeded (B,), if known
    """
    m = G.shape[-1]
    if chol is None:
        L, info = torch.linalg.cholesky_ex(A)
        bad = info != 0
    else:
        L, bad = chol[0], ~chol[1]
    if bad.any():  # not a law there: any finite value (masked or clipped by the caller)
        eye = torch.eye(A.shape[-1], dtype=A.dtype)
        L = L.clone()
        L[bad] = eye
    J = torch.cholesky_solve(G, L)  # (B, k, m)
    if first is None:
        a = G.transpose(-1, -2) @ J
        b = (G * resid[..., None]).sum(-2)
    else:
        eye = torch.eye(A.shape[-1], dtype=A.dtype)[:, :first].expand(A.shape[0], -1, -1)
        S = torch.cholesky_solve(eye, L)[:, :first]  # (B, first, first) [A⁻¹]_{first}
        Ls, info_s = torch.linalg.cholesky_ex(S)
        if (info_s != 0).any():
            Ls = torch.where((info_s != 0)[:, None, None], torch.eye(first, dtype=A.dtype), Ls)
        ZJ = torch.linalg.solve_triangular(Ls, J[:, :first], upper=False)
        zr = torch.linalg.solve_triangular(Ls, resid[:, :first, None], upper=False)
        a = ZJ.transpose(-1, -2) @ ZJ
        b = (ZJ.transpose(-1, -2) @ zr)[..., 0]
    iu = torch.triu_indices(m, m)
    return torch.cat([a[:, iu[0], iu[1]], b], -1)


_MEMO_SIZE = 3  # angle sets whose values are kept (a posterior's draws, its information grid, one more)


def memo_key(alpha: torch.Tensor, *extra):
    """A key for reusing values computed at the same angles (the draws of one posterior are
    evaluated for β | α, ν | α and the predictive checks): None when alpha carries a gradient."""
    if alpha.requires_grad:
        return None
    return (alpha.data_ptr(), tuple(alpha.shape), tuple(alpha.stride()), float(alpha.sum()), *extra)


def _unpack(values: torch.Tensor, m: int):
    """a (..., m, m), b (..., m) from packed statistics (..., E). ``a = J₁ᵀPJ₁`` is positive
    semi-definite (of rank 1 when one first-action entry is scored, so its determinant is 0 up to
    rounding); an interpolant can overshoot below that (near a support edge), so a matrix with a
    negative eigenvalue is projected onto the PSD cone (its negative eigenvalues set to 0; for
    m = 2 :func:`_conditional` does the same in closed form)."""
    iu = torch.triu_indices(m, m)
    n_a = iu.shape[1]
    a = values.new_zeros(*values.shape[:-1], m, m)
    a[..., iu[0], iu[1]] = values[..., :n_a]
    a[..., iu[1], iu[0]] = values[..., :n_a]
    if m == 1:
        return a.clamp_min(0.0), values[..., n_a:]
    bad = (torch.linalg.eigvalsh(a)[..., 0] < 0)
    if bool(bad.any()):
        lam, V = torch.linalg.eigh(a[bad])
        a = a.clone()
        a[bad] = (V * lam.clamp(min=0.0)[..., None, :]) @ V.transpose(-1, -2)
    return a, values[..., n_a:]


def _inverse(M: torch.Tensor) -> torch.Tensor:
    """The inverse of symmetric positive definite matrices (..., m, m) (m = 2: :func:`_conditional`)."""
    return 1.0 / M if M.shape[-1] == 1 else torch.linalg.inv(M)


def psd_cholesky(C: torch.Tensor) -> torch.Tensor:
    """A square root L (L Lᵀ = C) of symmetric PSD matrices (..., m, m): the Cholesky factor
    (closed form for m ≤ 2, clamped at 0 where C is singular up to rounding); for m > 2 an
    eigendecomposition where Cholesky fails (nearly singular C next to a support edge)."""
    m = C.shape[-1]
    if m == 1:
        return C.clamp_min(0.0).sqrt()
    if m == 2:
        l00 = C[..., 0, 0].clamp_min(0.0).sqrt()
        l10 = torch.where(l00 > 0, C[..., 0, 1] / torch.where(l00 > 0, l00, torch.ones_like(l00)),
                          torch.zeros_like(l00))
        l11 = (C[..., 1, 1] - l10**2).clamp_min(0.0).sqrt()
        zero = torch.zeros_like(l00)
        return torch.stack([torch.stack([l00, zero], -1), torch.stack([l10, l11], -1)], -2)
    L, info = torch.linalg.cholesky_ex(C)
    bad = info != 0
    if bool(bad.any()):
        lam, Q = torch.linalg.eigh(C[bad])
        L = L.clone()
        L[bad] = Q * lam.clamp(min=0.0).sqrt()[..., None, :]
    return L


def _precision(a: torch.Tensor, variances: torch.Tensor) -> torch.Tensor:
    """``a + Σ⁻¹`` (..., m, m): the per-unit-β posterior precision of ν."""
    return a + torch.diag_embed(1.0 / variances.to(a.dtype)).expand_as(a)


def _log_det_i_sigma_a(a: torch.Tensor, variances: torch.Tensor) -> torch.Tensor:
    """``log|I + Σa|`` (...,) (exactly 0 where a = 0 for m = 1; m = 2: :func:`_conditional`)."""
    m = a.shape[-1]
    sig = variances.to(a.dtype)
    if m == 1:
        return torch.log1p(sig[0] * a[..., 0, 0])
    return torch.logdet(torch.eye(m, dtype=a.dtype) + sig[:, None] * a)


def _conditional(stats: torch.Tensor, variances: torch.Tensor):
    """From packed statistics (..., E): ``b`` (..., m), ``V = (a + Σ⁻¹)⁻¹`` (..., m, m) (ν's
    per-unit-β posterior covariance), ``Vb`` (..., m) and ``log|I + Σa|`` (...,), with ``a``
    projected onto the PSD cone (:func:`_unpack`). For m = 2 (both tastes) elementwise in
    closed form, the 2 × 2 algebra written out (no batched small-matrix kernels; ``|I + Σa| =
    (1 + σ₀a₀₀)(1 + σ₁a₁₁) − σ₀σ₁a₀₁²``, exactly 1 where a = 0)."""
    m = len(variances)
    sig = variances.to(stats.dtype)
    if m != 2:
        a, b = _unpack(stats, m)
        V = _inverse(_precision(a, variances))
        return b, V, (V @ b[..., None])[..., 0], _log_det_i_sigma_a(a, variances)
    p, r, q, b0, b1 = stats.unbind(-1)  # a = [[p, r], [r, q]] (upper triangle, row-major), b
    half, rad = 0.5 * (p + q), torch.sqrt((0.5 * (p - q)) ** 2 + r**2)
    lo, hi = half - rad, half + rad
    neg = lo < 0  # project: λ₊ (a − λ₋ I) / (λ₊ − λ₋), or 0 if both eigenvalues are negative
    w = torch.where(hi > 0, hi / (hi - lo).clamp_min(torch.finfo(stats.dtype).tiny), torch.zeros_like(hi))
    p = torch.where(neg, w * (p - lo), p)
    q = torch.where(neg, w * (q - lo), q)
    r = torch.where(neg, w * r, r)
    m00, m11 = p + 1.0 / sig[0], q + 1.0 / sig[1]
    det = m00 * m11 - r * r
    v00, v01, v11 = m11 / det, -r / det, m00 / det
    V = torch.stack([torch.stack([v00, v01], -1), torch.stack([v01, v11], -1)], -2)
    Vb = torch.stack([v00 * b0 + v01 * b1, v01 * b0 + v11 * b1], -1)
    logdet = torch.log((1 + sig[0] * p) * (1 + sig[1] * q) - sig[0] * sig[1] * r * r)
    return torch.stack([b0, b1], -1), V, Vb, logdet


def integrate_stats(q: torch.Tensor, ld: torch.Tensor, stats: torch.Tensor, variances: torch.Tensor):
    """Q', L' (..., N) from Q, L (..., N), the packed statistics (..., N, E) and diag(Σ) (m,):
    ``Q' = Q + ½ bᵀ(a + Σ⁻¹)⁻¹b``, ``L' = L − log|I + Σa|``."""
    b, _, Vb, logdet = _conditional(stats, variances)
    return q + 0.5 * (b * Vb).sum(-1), ld - logdet


@dataclass
class NuisanceParts:
    """Interpolants in α of the nuisance statistics of N windows (see the module docstring).

    stats : list of E :class:`ChebyshevLogLik` (N,), the packed ``[a upper triangle, b]``
    variances : (m,) diag(Σ) per unit β
    names : the ν axis (a subset of :data:`NUISANCE_NAMES`)
    offset : (N, m) the value at ν = 0 of each parameter (assumed v_des [m/s]; κ = 1)
    """

    stats: list
    variances: torch.Tensor
    names: tuple
    offset: torch.Tensor
    _memo: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def m(self) -> int:
        return len(self.names)

    def subset(self, idx) -> NuisanceParts:
        return NuisanceParts([s[idx] for s in self.stats], self.variances, self.names, self.offset[idx])

    def scaled(self, w) -> NuisanceParts:
        return NuisanceParts([s.scaled(w) for s in self.stats], self.variances, self.names, self.offset)

    def composite(self, comp, offset_rows) -> NuisanceParts:
        """``comp`` maps an interpolant to its prefix sums; ``offset_rows`` (R,) the window of each row."""
        return NuisanceParts([comp(s) for s in self.stats], self.variances, self.names, self.offset[offset_rows])

    def _at(self, alpha: torch.Tensor, stats: torch.Tensor | None = None):
        """At alpha (..., N): ``b`` (..., N, m), ``V = (a + Σ⁻¹)⁻¹``, ``Vb`` (..., N, m) and
        ``log|I + Σa|`` (..., N), kept for the last few angle sets (the draws of a posterior are
        used for β | α, ν | α and the checks); ``stats`` (..., N, E): the statistics' values at
        alpha where the caller has them."""
        key = memo_key(alpha)
        if key is not None and key in self._memo:
            return self._memo[key]
        if stats is None:
            stats = evaluate_many(self.stats, alpha)
        out = _conditional(stats, self.variances)
        if key is not None:
            while len(self._memo) >= _MEMO_SIZE:
                self._memo.pop(next(iter(self._memo)))
            self._memo[key] = out
        return out

    def apply(self, q: torch.Tensor, ld: torch.Tensor, alpha: torch.Tensor, stats: torch.Tensor | None = None):
        """Q', L' (..., N) from Q, L (..., N) at alpha (..., N) [rad] (``stats``: see :meth:`_at`)."""
        b, _, Vb, logdet = self._at(alpha, stats)
        return q + 0.5 * (b * Vb).sum(-1), ld - logdet

    def posterior(self, alpha: torch.Tensor):
        """Mean (..., N, m) (absolute: offset + E[ν | α]) and per-unit-β covariance
        (..., N, m, m) of ν | α, β, u (divide the covariance by β)."""
        _, V, Vb, _ = self._at(alpha)
        return self.offset + Vb, V


def fit_stats(values: torch.Tensor, low: float, high: float) -> list:
    """One :class:`ChebyshevLogLik` per statistic from values (P, N, E) at the Lobatto nodes."""
    return [ChebyshevLogLik.fit(values[..., e].T.contiguous(), low, high) for e in range(values.shape[-1])]
