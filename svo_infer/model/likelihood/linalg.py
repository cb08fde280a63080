"""Linear algebra of −H: Cholesky with margin, the smooth eigenvalue floor, floored solves and inverses."""

from __future__ import annotations

import torch

from svo_infer.model.likelihood.constants import _MARGIN, REG_FLOOR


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
