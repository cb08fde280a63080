"""Demo-mode Laplace formulas: log P(u | α) and its parts, at given angles or shared nodes (differentiable)."""

from __future__ import annotations

import torch

from svo_infer.model.likelihood.constants import _LOG2PI, _MARGIN, ACTION_SETS, REG_FLOOR
from svo_infer.model.likelihood.linalg import _quad_logdet, eigenvalue_floor
from svo_infer.model.reward import trig_combine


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
