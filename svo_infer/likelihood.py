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
once per window (:meth:`svo_infer.reward.RewardModel.derivatives`); any α is then a weighted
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

Regularisation rule (smooth in α, counted): a window whose ``−H(α)`` is not positive definite
with margin ``REG_FLOOR`` at every interpolation node is regularised at all α by a softplus
floor on the eigenvalues of ``−H(α)``: ``λ ↦ ε + ε·softplus((λ − ε)/ε)`` with ``ε = REG_FLOOR``
(``≈ λ`` for ``λ ≫ ε``). Such windows are listed in ``diagnostics["regularised"]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from .constraints import ConstraintRule
from .reward import RewardDerivatives, RewardModel, trig_combine

__all__ = [
    "DEFAULT_DEGREE",
    "LikelihoodSpec",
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
]

DEFAULT_DEGREE = 32  # Chebyshev degree of the per-window interpolant (error ≈ 1e-11 nats, docs/model.md)
MAX_DEGREE = 128  # windows whose interpolation error exceeds INTERP_TOL are refitted up to this degree
INTERP_TOL = 1e-3  # [nats] target interpolation error of a window's likelihood
LAPLACE_MODES = ("demo", "optimum")
SCORINGS = ("window", "first-action")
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
    """

    coeffs: torch.Tensor
    dcoeffs: torch.Tensor
    low: float
    high: float
    error: torch.Tensor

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
        return ChebyshevLogLik(self.coeffs[idx], self.dcoeffs[idx], self.low, self.high, self.error[idx])

    def scaled(self, w: torch.Tensor) -> ChebyshevLogLik:
        """The interpolants of ``w_n · log P_n`` (w: (N,)): a likelihood raised to a power."""
        w = torch.as_tensor(w, dtype=self.coeffs.dtype)
        return ChebyshevLogLik(self.coeffs * w[:, None], self.dcoeffs * w[:, None], self.low, self.high,
                               self.error * w)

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
            return _clenshaw1(x, self.coeffs.T.contiguous())
        if x.numel() <= _DIRECT_MAX and not x.requires_grad:
            # small batches (a few windows × chains, e.g. the steps of a sequential update): one
            # T_k(x) = cos(k arccos x) table instead of M sequential Clenshaw steps (12× fewer
            # kernel launches; agrees to ~1e-13); Clenshaw's fixed cost wins for large batches
            k = torch.arange(self.coeffs.shape[1], dtype=x.dtype)
            T = torch.cos(torch.acos(x)[..., None] * k)
            return (T * self.coeffs).sum(-1), (T * self.dcoeffs).sum(-1) / half
        ll, dll = _clenshaw2(x, self.coeffs.T.contiguous(), self.dcoeffs.T.contiguous())
        return ll, dll / half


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
        """β-marginal log-likelihood from the parts (broadcasting)."""
        a, b = float(self.shape), float(self.rate)
        ad = a + 0.5 * dof
        return (torch.lgamma(ad) - math.lgamma(a) + a * math.log(b) - ad * torch.log(b - data)
                + 0.5 * logdet - 0.5 * dof * _LOG2PI)

    def conditional(self, data: torch.Tensor, dof: torch.Tensor):
        """(shape, rate) of the Gamma law of β given α (through its data term Q(α))."""
        return float(self.shape) + 0.5 * dof, float(self.rate) - data

    def to_dict(self) -> dict:
        return {"shape": float(self.shape), "rate": float(self.rate)}


# ---------------------------------------------------------------------------- specification
@dataclass(frozen=True)
class LikelihoodSpec:
    """What a likelihood is, as one value that travels through every entry point.

    Parameters
    ----------
    reward : RewardModel, optional
        Feature weights and discount (default weights).
    laplace : {"demo", "optimum"}
        Where log Z is Laplace-expanded (module docstring).
    actions : {"both", "longitudinal", "lateral"}
        Which action entries are scored (one axis: its conditional law given the other).
    degree : int
        Chebyshev degree of the per-window interpolants (default :data:`DEFAULT_DEGREE`).
    newton_steps : int
        Newton iterations of the optimum expansion.
    attention : TemporalAttention, optional
        Per-step weights w_t of the reward (``attention.step_weights(windows)``).
    rationality : RationalityPrior, optional
        Infer the rationality β (``R = β R_α``) with this Gamma prior: the α-likelihood is then
        the β-marginal and posteriors carry β draws. None (default) fixes β = 1 (the paper).
    scoring : {"window", "first-action"}
        ``"window"``: the likelihood of all of a window's actions (the paper). ``"first-action"``:
        drivers re-plan — the recorded action at a window's first step is the first action of a
        plan made there, scored by the first-action marginal of the window's Laplace Gaussian,
        so stride-1 windows along a track count every action exactly once (no overlap weights).
    censor : ConstraintRule, optional
        Leave out of the likelihood the windows whose first recorded action sits at a physical
        or safety bound (:mod:`svo_infer.constraints`): their likelihood power is 0, they are
        counted in ``censored``. Needs ``scoring="first-action"`` (one action per window).

    Examples
    --------
    >>> spec = LikelihoodSpec(actions="longitudinal", rationality=RationalityPrior())  # doctest: +SKIP
    >>> svo.estimate(wins, likelihood=spec, sampler="grid")                          # doctest: +SKIP
    """

    reward: RewardModel | None = None
    laplace: str = "demo"
    actions: str = "both"
    degree: int = DEFAULT_DEGREE
    newton_steps: int = 20
    attention: object = None
    rationality: RationalityPrior | None = None
    scoring: str = "window"
    censor: ConstraintRule | None = None

    def __post_init__(self):
        if self.reward is None:
            object.__setattr__(self, "reward", RewardModel())
        if not isinstance(self.reward, RewardModel):
            raise TypeError(f"LikelihoodSpec: reward must be a RewardModel, found {type(self.reward).__name__}")
        if self.laplace not in LAPLACE_MODES:
            raise ValueError(f"laplace must be one of {LAPLACE_MODES}, found {self.laplace!r}")
        if self.actions not in ACTION_SETS:
            raise ValueError(f"actions must be one of {tuple(ACTION_SETS)}, found {self.actions!r}")
        if self.scoring not in SCORINGS:
            raise ValueError(f"scoring must be one of {SCORINGS}, found {self.scoring!r}")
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
        """A copy with some fields changed (``dataclasses.replace``)."""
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
                                 rationality=self.rationality, scoring=self.scoring, censor=self.censor)

    def to_dict(self) -> dict:
        """JSON-serialisable description (batch manifests, NetCDF attrs)."""
        return {"reward": self.reward.to_dict(), "laplace": self.laplace, "actions": self.actions,
                "degree": int(self.degree), "newton_steps": int(self.newton_steps),
                "attention": None if self.attention is None else self.attention.state_json(),
                "rationality": None if self.rationality is None else self.rationality.to_dict(),
                "scoring": self.scoring,
                "censor": None if self.censor is None else self.censor.to_dict()}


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
    return ChebyshevLogLik(torch.cat([f.coeffs, z], 1), torch.cat([f.dcoeffs, z], 1), f.low, f.high, f.error.clone())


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
                                   _composite_table(c.error, sequences, lam))

        return LikelihoodParts(comp(self.data), comp(self.logdet), _composite_table(self.dof, sequences, lam))

    def value(self, alpha: torch.Tensor, rationality: RationalityPrior | None = None) -> torch.Tensor:
        """log-likelihood at alpha (..., N): β = 1, or the β-marginal under ``rationality``."""
        q = self.data(alpha, with_grad=False)
        ld = self.logdet(alpha, with_grad=False)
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
            nodes = ChebyshevLogLik.nodes(self.low, self.high, p.data.coeffs.shape[1] - 1)
            vals = p.value(nodes[:, None].expand(-1, len(p)), self.rationality)  # (P, N)
            interp = ChebyshevLogLik.fit(vals.T.contiguous(), self.low, self.high)
            # the error of the parts' interpolants carries over (the marginal is smooth in them)
            interp.error = interp.error + p.data.error + 0.5 * p.logdet.error
            self._interp = interp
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

    def diagnostics(self) -> dict:
        """Regularised windows and the largest interpolation error [nats]."""
        interp = self.interpolant()
        return {
            "regularised": np.flatnonzero(self.regularised.numpy()).tolist(),
            "n_regularised": int(self.regularised.sum()),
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
    """

    def __init__(self, windows, reward: RewardModel | None = None, laplace: str = "demo",
                 low: float = -math.pi / 2, high: float = math.pi, degree: int = DEFAULT_DEGREE,
                 step_weights=None, derivatives: RewardDerivatives | None = None,
                 newton_steps: int = 20, actions: str = "both", rationality: RationalityPrior | None = None,
                 scoring: str = "window", censor=None):
        spec = LikelihoodSpec(reward=reward, laplace=laplace, actions=actions, degree=degree,
                              newton_steps=newton_steps, rationality=rationality,
                              scoring=scoring, censor=censor)  # validates the options
        if not high > low:
            raise ValueError(f"support must have low < high, found [{low}, {high}]")
        self.spec = spec
        self.windows = windows
        self.reward = spec.reward
        self.laplace = laplace
        self.rationality = rationality
        self.scoring = scoring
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
        """Q(α), L(α) (P, N) evaluated directly (no interpolation) at alpha (P, N) [rad]."""
        if self.laplace == "demo":
            if self.scoring == "window":
                q, ld, _ = demo_parts(self.groups, alpha, self.regularised)
                return q, ld
            _, grad, hess = self.groups
            g = trig_combine(grad, alpha)
            A = -trig_combine(hess, alpha)
            # the plan's Gaussian at the demonstration: mean u + A⁻¹g, covariance A⁻¹
            return self._first_action_parts(A, -torch.linalg.solve(A, g[..., None])[..., 0])
        return self._optimum(alpha)

    def _first_action_parts(self, A: torch.Tensor, resid: torch.Tensor):
        """Q, L of the first action's marginal: resid (…, d) = observed − plan mean, A (…, d, d)
        the plan's precision (−H) on the scored entries."""
        k = self.dof
        S = _floored_inverse(A)[..., :k, :k]
        r = resid[..., :k]
        L = torch.linalg.cholesky(S)
        z = torch.linalg.solve_triangular(L, r[..., None], upper=False)[..., 0]
        return -0.5 * z.pow(2).sum(-1), -2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)

    def log_prob(self, alpha: torch.Tensor) -> torch.Tensor:
        """Direct (non-interpolated) ``log P`` at alpha (P, N) or (N,) [rad]."""
        alpha = torch.as_tensor(alpha, dtype=torch.float64)
        squeeze = alpha.dim() == 1
        alpha = alpha[None] if squeeze else alpha
        q, ld = self.direct_parts(alpha)
        dof = torch.full((alpha.shape[-1],), float(self.dof), dtype=torch.float64)
        if self.rationality is None:
            ll = q + 0.5 * ld - 0.5 * dof * _LOG2PI
        else:
            ll = self.rationality.marginal(q, ld, dof)
        ll = torch.where(self.censored, torch.zeros_like(ll), ll)  # censored: likelihood power 0
        return ll[0] if squeeze else ll

    def diagnostics(self) -> dict:
        """Regularised and censored windows and the largest interpolation error [nats]."""
        out = super().diagnostics()
        out["censored"] = np.flatnonzero(self.censored.numpy()).tolist()
        out["n_censored"] = int(self.censored.sum())
        return out

    def _optimum(self, alpha):
        """Optimum expansion at alpha (P, N): Q = R(u) − R(u*(α)) and L = log|−H(u*)| (window
        scoring) or the first action's marginal parts. Newton runs over the scored entries (the
        conditional optimum given the others, for one axis)."""
        P, N = alpha.shape
        idx = np.tile(np.arange(N), P)
        wins = self.windows[idx]
        a = alpha.reshape(-1)
        sw = None if self.step_weights is None else self.step_weights[idx]
        u_demo = wins.flat_actions()
        w = self.reward.angle_weights(a)  # (P·N, F)
        e = self._entries

        def r_at(ws, u, wt, sw_):
            return (self.reward.values(ws, u, sw_) * wt).sum(-1)

        r_demo = r_at(wins, u_demo, w, sw)
        u = u_demo.clone()
        reg = self.regularised[idx]
        r_u = r_demo.clone()
        active = np.arange(len(a))  # Newton continues only where it has not converged
        for _ in range(self.newton_steps):
            wa, ua, wta = wins[active], u[active], w[active]
            swa = None if sw is None else sw[active]
            _, g, H = self.reward.combined(wa, ua, wta, swa)
            step = torch.zeros_like(ua)
            step[:, e] = _floored_solve(-H[:, e][:, :, e], g[:, e])
            t = torch.ones(len(active), dtype=u.dtype)
            ra = r_u[active]
            for _ls in range(8):  # backtracking: accept the largest step that does not lower R
                r_c = r_at(wa, ua + t[:, None] * step, wta, swa)
                better = r_c >= ra - 1e-12
                if better.all():
                    break
                t = torch.where(better, t, 0.5 * t)
            u[active] = ua + t[:, None] * step
            r_u[active] = r_at(wa, u[active], wta, swa)
            moving = (step.abs().max(-1).values >= 1e-9).numpy()
            active = active[moving]
            if len(active) == 0:
                break
        _, _, H = self.reward.combined(wins, u, w, sw)
        A = -H[:, e][:, :, e]
        if self.scoring == "first-action":
            q, ld = self._first_action_parts(A, (u_demo - u)[:, e])
            return q.reshape(P, N), ld.reshape(P, N)
        _, logdet, _ = _quad_logdet(A, torch.zeros_like(u[:, e]), reg)
        return (r_demo - r_u).reshape(P, N), logdet.reshape(P, N)

    # ----------------------------------------------------------------- parts
    def _node_values(self, nodes: torch.Tensor):
        """Q, L (P, N) at shared nodes (P,) and the regularised windows (N,)."""
        alpha = nodes[:, None].expand(-1, len(self.windows))
        with torch.no_grad():
            if self.laplace == "demo" and self.scoring == "window":
                cert = _weyl_lower_bound(self.groups[2], nodes) > _MARGIN * REG_FLOOR
                qs, lds, bads = [], [], []
                for j in range(0, len(self.windows), _NODE_CHUNK):  # cache-sized blocks of windows
                    sl = slice(j, j + _NODE_CHUNK)
                    grp = tuple(t[sl] for t in self.groups)
                    q_j, ld_j, ok_j = demo_parts_at_nodes(grp, nodes, certified=cert[:, sl])
                    bad_j = ~ok_j.all(0)
                    if bad_j.any():  # smooth in α: the floor at every node of such a window
                        q_j, ld_j, _ = demo_parts_at_nodes(grp, nodes, certified=cert[:, sl], regularise=bad_j)
                    qs.append(q_j)
                    lds.append(ld_j)
                    bads.append(bad_j)
                return torch.cat(qs, 1), torch.cat(lds, 1), torch.cat(bads)
            A0 = -trig_combine(self.groups[2], alpha)
            _, _, ok = _quad_logdet(A0, A0.new_zeros(A0.shape[:-1]))
            self.regularised = ~ok.all(0)
            q, ld = self.direct_parts(alpha)
            return q, ld, self.regularised

    def _sub(self, idx, degree: int) -> LaplaceLikelihood:
        """The likelihood of windows ``idx`` at another interpolation degree (same derivatives)."""
        sw = None if self.step_weights is None else self.step_weights[idx]
        return LaplaceLikelihood(self.windows[idx], self.reward, laplace=self.laplace, low=self.low, high=self.high,
                                 degree=degree, step_weights=sw, derivatives=self.derivs[idx],
                                 newton_steps=self.newton_steps, actions=self.actions,
                                 rationality=self.rationality, scoring=self.scoring)

    def parts(self) -> LikelihoodParts:
        """The per-window interpolants of Q(α) and L(α) (built once, cached).

        The degree adapts per window: windows whose estimated interpolation error exceeds
        :data:`INTERP_TOL` nats at ``degree`` are refitted at twice the degree, up to
        :data:`MAX_DEGREE` (``degree_used`` (N,) records it; coefficient tables are padded with
        zeros to the largest degree used)."""
        if self._parts is None:
            nodes = ChebyshevLogLik.nodes(self.low, self.high, self.degree)
            q, ld, self.regularised = self._node_values(nodes)
            fq = ChebyshevLogLik.fit(q.T.contiguous(), self.low, self.high)
            fl = ChebyshevLogLik.fit(ld.T.contiguous(), self.low, self.high)
            self.degree_used = torch.full((len(self.windows),), self.degree, dtype=torch.long)
            deg = self.degree
            todo = torch.nonzero(fq.error + 0.5 * fl.error > INTERP_TOL)[:, 0]
            while len(todo) and deg < MAX_DEGREE:
                deg = min(2 * deg, MAX_DEGREE)
                sub = self._sub(todo.numpy(), deg)
                q2, ld2, reg2 = sub._node_values(ChebyshevLogLik.nodes(self.low, self.high, deg))
                gq = ChebyshevLogLik.fit(q2.T.contiguous(), self.low, self.high)
                gl = ChebyshevLogLik.fit(ld2.T.contiguous(), self.low, self.high)
                fq, fl = (_pad(f, deg) for f in (fq, fl))
                for f, g in ((fq, gq), (fl, gl)):
                    f.coeffs[todo], f.dcoeffs[todo], f.error[todo] = g.coeffs, g.dcoeffs, g.error
                self.regularised[todo] = reg2
                self.degree_used[todo] = deg
                todo = todo[(gq.error + 0.5 * gl.error) > INTERP_TOL]
            parts = LikelihoodParts(fq, fl, torch.full((len(self.windows),), float(self.dof), dtype=torch.float64))
            if self.censored.any():  # constrained actions carry no evidence about the preference
                parts = parts.scaled((~self.censored).double())
            self._parts = parts
        return self._parts

