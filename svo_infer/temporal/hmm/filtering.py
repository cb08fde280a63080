"""Exact scaled forward filtering and backward smoothing on the α grid, batched over tracks; the
same evidence by Pyro's ``DiscreteHMM``; and the outer quadrature over a track's rationality β
(see :mod:`svo_infer.temporal.hmm`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from svo_infer.temporal.hmm.kernel import HMMKernel

__all__ = ["HMMPosterior", "forward_backward", "scaled_emission", "discrete_hmm_log_likelihood", "beta_forward_backward"]

_F64 = torch.float64
_LOG2PI = math.log(2 * math.pi)


# ---------------------------------------------------------------------------- forward-backward
@dataclass
class HMMPosterior:
    """What :func:`forward_backward` returns (B tracks, T steps, G grid points).

    filtered : (B, T, G) masses of ``α_t | a_{0..t}``
    smoothed : (B, T, G) masses of ``α_t | a_{0..T_b−1}`` (None with ``smooth=False``)
    log_norm : (B, T) log normalisers ``log p(a_t | a_{<t})`` [nats] (0 on padded steps)
    loglik : (B,) track log marginal likelihood ``log p(a_{0..T_b−1})`` [nats]
    """

    filtered: torch.Tensor
    smoothed: torch.Tensor | None
    log_norm: torch.Tensor
    loglik: torch.Tensor


def _prep(log_emission, mask, gaps):
    le = torch.as_tensor(log_emission, dtype=_F64)
    if le.ndim != 3:
        raise ValueError(f"log_emission must be (B, T, G), found {tuple(le.shape)}")
    B, T, _ = le.shape
    m = (
        torch.ones(B, T, dtype=torch.bool)
        if mask is None
        else torch.as_tensor(mask, dtype=torch.bool)
    )
    if m.shape != (B, T):
        raise ValueError(f"mask must be (B, T) = {(B, T)}, found {tuple(m.shape)}")
    n = (
        torch.ones(B, T, dtype=torch.long)
        if gaps is None
        else torch.as_tensor(gaps, dtype=torch.long)
    )
    if n.shape != (B, T):
        raise ValueError(f"gaps must be (B, T) = {(B, T)}, found {tuple(n.shape)}")
    n = torch.where(m, n, torch.ones_like(n))
    if bool((n < 1).any()):
        raise ValueError("gaps must be ≥ 1 step")
    le = torch.where(m[..., None], le, torch.zeros_like(le))
    return le, m, n


def scaled_emission(log_emission, mask=None, gaps=None):
    """The emissions as :func:`forward_backward` uses them: ``(e, mx, mask, gaps)`` with
    ``e = exp(log_emission − mx)`` (B, T, G) in [0, 1], ``mx`` (B, T, 1) each step's maximum; a
    caller that runs several kernels on the same emissions (a ρ search) computes it once."""
    le, m, n = _prep(log_emission, mask, gaps)
    mx = le.max(-1, keepdim=True).values
    mx = torch.where(torch.isfinite(mx), mx, torch.zeros_like(mx))
    return torch.exp(le - mx), mx, m, n


def forward_backward(
    log_emission, kernel: HMMKernel, mask=None, gaps=None, smooth: bool = True, prepared=None
) -> HMMPosterior:
    """Exact filtering and smoothing of α_t on the grid, batched over tracks.

    Parameters
    ----------
    log_emission : (B, T, G) ``log p(a_t | α_t = α_g)`` [nats]; −inf allowed (zero likelihood)
        but not on a whole row of a valid step.
    kernel : HMMKernel (its grid's prior is the law of α_0).
    mask : (B, T) bool, True on a track's steps (padding at the end; default all True).
    gaps : (B, T) int, steps between action t − 1 and action t (entry 0 unused; default 1).
    smooth : also run the backward pass.
    prepared : :func:`scaled_emission` of these arguments, in place of them (log_emission,
        mask and gaps are then ignored).

    Returns
    -------
    HMMPosterior
    """
    e, mx, m, n = scaled_emission(log_emission, mask, gaps) if prepared is None else prepared
    B, T, G = e.shape
    pred = kernel.grid.prior.expand(B, G)
    filt, logc = [], []
    for t in range(T):
        if t > 0:
            pred = kernel.predict(filt[-1], n[:, t])
        u = pred * e[:, t]
        c = u.sum(-1, keepdim=True)
        filt.append(u / c)
        logc.append(c[:, 0].log() + mx[:, t, 0])
    filtered = torch.stack(filt, 1)
    log_norm = torch.where(m, torch.stack(logc, 1), torch.zeros(B, T, dtype=_F64))
    loglik = log_norm.sum(-1)
    smoothed = None
    if smooth:
        c = torch.exp(torch.stack(logc, 1) - mx[..., 0])  # (B, T) scaled normalisers
        b = torch.ones(B, G, dtype=_F64)
        sm = [None] * T
        sm[T - 1] = filt[T - 1]
        for t in range(T - 2, -1, -1):
            b = kernel.back(e[:, t + 1] * b, n[:, t + 1]) / c[:, t + 1, None]
            g = filt[t] * b
            sm[t] = g / g.sum(-1, keepdim=True)
        smoothed = torch.stack(sm, 1)
    return HMMPosterior(filtered, smoothed, log_norm, loglik)


# ---------------------------------------------------------------------------- Pyro
def _tabulated_dist(G: int):
    """An observation law for :class:`pyro.distributions.DiscreteHMM` whose 'observation' at a
    step is the emission table itself: state g scores ``value[..., g]``."""
    from pyro.distributions import TorchDistribution
    from torch.distributions import constraints

    class _Tabulated(TorchDistribution):
        arg_constraints: dict = {}
        support = constraints.real_vector

        def __init__(self):
            super().__init__(
                batch_shape=torch.Size([G]), event_shape=torch.Size([G]), validate_args=False
            )

        def log_prob(self, value):  # value (..., 1, G) → (..., G): state g's entry g
            v = value.expand(*value.shape[:-2], G, G)
            return torch.diagonal(v, dim1=-2, dim2=-1)

    return _Tabulated()


def discrete_hmm_log_likelihood(
    log_emission, kernel: HMMKernel, mask=None, gaps=None
) -> torch.Tensor:
    """Track log marginal likelihoods (B,) [nats] by :class:`pyro.distributions.DiscreteHMM`.

    Same arguments as :func:`forward_backward`. The first step's law is the grid prior (a first
    transition whose every row is π), later steps use ``T^n`` (dense, O(B T G²) memory);
    differentiable in ``kernel.rho`` and (a tensor) ``kernel.tau``.
    """
    from pyro.distributions import DiscreteHMM

    le, m, n = _prep(log_emission, mask, gaps)
    B, T, G = le.shape
    logpi = kernel.grid.log_prior
    if kernel.walk is None:
        r = kernel.rho_n(n.to(_F64))[..., None, None]  # (B, T, 1, 1)
        mat = (1 - r) * torch.eye(G, dtype=_F64) + r * kernel.grid.prior
    else:
        if bool((n != 1).any()):
            raise ValueError("discrete_hmm_log_likelihood: gaps of more than one step need tau = 0")
        mat = kernel.matrix().expand(B, T, G, G)
    logits = torch.log(mat)
    logits = torch.cat([logpi.expand(B, 1, G, G), logits[:, 1:]], 1)
    hmm = DiscreteHMM(logpi, logits, _tabulated_dist(G), validate_args=False)
    return hmm.log_prob(le)



# ---------------------------------------------------------------------------- β quadrature
_EMISSION_CACHE_MAX = 40_000_000  # numbers (320 MB) of one cached emission tensor of beta_forward_backward


def _parts_emission(Q, L, dof, beta):
    """log e (B, K, T, G) for β nodes (B, K): β Q + (dof/2) log β + ½ L − (dof/2) log 2π."""
    b = beta[:, :, None, None]
    d = dof[:, None, :, None]
    return b * Q[:, None] + 0.5 * d * torch.log(b) + 0.5 * L[:, None] - 0.5 * d * _LOG2PI


def _beta_nodes(lo, hi, K):
    """(B, K) log-β nodes uniform on [lo, hi] (B,) and log trapezoid weights (of d log β)."""
    t = torch.linspace(0, 1, K, dtype=_F64)
    u = lo[:, None] + (hi - lo)[:, None] * t
    h = (hi - lo)[:, None] / (K - 1)
    w = torch.ones(K, dtype=_F64)
    w[0] = w[-1] = 0.5
    return u, torch.log(h * w)


def beta_prior_nodes(rationality, B: int, K: int):
    """Stage 1 of the β quadrature: the log density of u = log β under ``rationality``'s
    Gamma(a, r) (a callable), and (B, K) log-β nodes uniform between the prior's 1e-6 and
    1 − 1e-6 quantiles."""
    from scipy.stats import gamma as gamma_law

    a, r = float(rationality.shape), float(rationality.rate)

    def log_prior_u(u):
        return a * math.log(r) - math.lgamma(a) + a * u - r * torch.exp(u)

    lo = torch.full((B,), math.log(gamma_law.ppf(1e-6, a, scale=1 / r)), dtype=_F64)
    hi = torch.full((B,), math.log(gamma_law.ppf(1 - 1e-6, a, scale=1 / r)), dtype=_F64)
    u1, _ = _beta_nodes(lo, hi, K)
    return log_prior_u, u1


def beta_stage2_nodes(u1, lp1, K: int, window: float = 30.0):
    """Stage 2: (B, K) log-β nodes and log trapezoid weights on the region where the stage-1 log
    posterior ``lp1`` (B, K) at nodes ``u1`` is within ``window`` nats of its maximum (one more
    node on each side)."""
    keep = lp1 > lp1.max(-1, keepdim=True).values - window
    idx = torch.arange(u1.shape[1])
    first = torch.where(keep, idx, u1.shape[1]).min(-1).values
    last = torch.where(keep, idx, -1).max(-1).values
    lo2 = u1.gather(1, (first - 1).clamp(min=0)[:, None])[:, 0]
    hi2 = u1.gather(1, (last + 1).clamp(max=u1.shape[1] - 1)[:, None])[:, 0]
    return _beta_nodes(lo2, hi2, K)


def beta_forward_backward(
    Q,
    L,
    dof,
    kernel: HMMKernel,
    rationality,
    mask=None,
    gaps=None,
    n_beta: int = 48,
    smooth: bool = True,
    pit: bool = False,
    cache: dict | None = None,
) -> dict:
    """HMM over α_t with one β per track integrated out by quadrature in log β.

    Parameters
    ----------
    Q, L : (B, T, G) the data term and log-determinant of each step on the grid (padded steps
        arbitrary; they are masked).
    dof : (B, T) scored entries per step.
    kernel : HMMKernel.
    rationality : :class:`~svo_infer.model.likelihood.RationalityPrior` (Gamma(shape, rate) on β).
    mask, gaps : as in :func:`forward_backward`.
    n_beta : β nodes per stage (two stages).
    pit : also return ``pit`` (B, T), the posterior predictive PIT of each step's action under the
        smoothed joint law of (α_t, β): ``Σ_k w_k Σ_g p_k(α_t = g) F_χ²(d)(−2 β_k Q(g))``
        (:mod:`svo_infer.infer.checks`); needs ``smooth``.
    cache : optional dict, shared by calls on the same ``Q, L, dof, mask`` that differ only in
        ``kernel`` (a ρ search): the emissions at the β nodes do not depend on the kernel, so those
        of stage 1 (fixed nodes) and of the last stage-2 node set are kept in it and reused (at
        most :data:`_EMISSION_CACHE_MAX` numbers each).

    Returns
    -------
    dict ``filtered, smoothed`` (B, T, G) masses, ``loglik`` (B,) [nats], ``cum_loglik`` (B, T)
    ``log p(a_{0..t})`` [nats], ``beta_mean, beta_sd`` (B,) posterior moments of β given the whole
    track, ``beta_nodes`` (B, K), ``beta_weights`` (B, K) posterior weights.
    """
    Q, L = torch.as_tensor(Q, dtype=_F64), torch.as_tensor(L, dtype=_F64)
    dof = torch.as_tensor(dof, dtype=_F64)
    B, T, G = Q.shape
    K = int(n_beta)
    m = (
        torch.ones(B, T, dtype=torch.bool)
        if mask is None
        else torch.as_tensor(mask, dtype=torch.bool)
    )
    mk = m[:, None].expand(B, K, T).reshape(B * K, T)
    nk = None if gaps is None else torch.as_tensor(gaps)[:, None].expand(B, K, T).reshape(B * K, T)

    def run(u, do_smooth, key):
        hit = None if cache is None else cache.get(key)
        if hit is not None and torch.equal(hit[0], u):
            prep = hit[1]
        else:
            prep = scaled_emission(_parts_emission(Q, L, dof, torch.exp(u)).reshape(B * K, T, G), mk, nk)
            if cache is not None and prep[0].numel() <= _EMISSION_CACHE_MAX:
                cache[key] = (u.clone(), prep)
        return forward_backward(None, kernel, smooth=do_smooth, prepared=prep)

    log_prior_u, u1 = beta_prior_nodes(rationality, B, K)
    with torch.no_grad():
        lp1 = run(u1, False, "stage1").loglik.reshape(B, K) + log_prior_u(u1)
    u, lw = beta_stage2_nodes(u1, lp1, K)
    post = run(u, smooth, "stage2")
    ll = post.loglik.reshape(B, K)
    base = lw + log_prior_u(u)  # (B, K) prior quadrature weights in log β
    logw = base + ll
    loglik = torch.logsumexp(logw, -1)
    w = torch.softmax(logw, -1)
    # filtered: β weights given the actions up to t
    cum = post.log_norm.reshape(B, K, T).cumsum(-1)
    wt = torch.softmax(base[..., None] + cum, 1)  # (B, K, T)
    cum_loglik = torch.logsumexp(base[..., None] + cum, 1)  # (B, T)
    filtered = (wt[..., None] * post.filtered.reshape(B, K, T, G)).sum(1)
    smoothed = None
    if smooth:
        smoothed = (w[..., None, None] * post.smoothed.reshape(B, K, T, G)).sum(1)
    beta = torch.exp(u)
    pit_bt = None
    if pit and smooth:
        from svo_infer.infer.checks import chi2_cdf

        # β nodes whose posterior weight is below 1e-15 on every track are left out of the sum
        # (they change a PIT by less than K · 1e-15)
        used = torch.nonzero((w > 1e-15).any(0))[:, 0]

        def cdf(nodes):  # F_χ²(d)(−2 β Q) at β nodes (B, k): the same for every ρ at the same nodes
            return torch.nan_to_num(chi2_cdf(-2.0 * nodes[:, :, None, None] * Q.clamp(max=0.0)[:, None],
                                             dof[:, None, :, None]), nan=0.0)

        hit = None if cache is None else cache.get("pit")
        if hit is not None and torch.equal(hit[0], u):
            f = hit[1][:, used]
        elif cache is not None and B * K * T * G <= _EMISSION_CACHE_MAX:
            f_all = cdf(beta)
            cache["pit"] = (u.clone(), f_all)
            f = f_all[:, used]
        else:
            f = cdf(beta[:, used])
        sm = post.smoothed.reshape(B, K, T, G)[:, used]
        pit_bt = (w[:, used, None] * (sm * f).sum(-1)).sum(1)
    bm = (w * beta).sum(-1)
    bsd = ((w * (beta - bm[:, None]) ** 2).sum(-1)).clamp(min=0).sqrt()
    return {
        "filtered": filtered,
        "smoothed": smoothed,
        "loglik": loglik,
        "cum_loglik": cum_loglik,
        "beta_mean": bm,
        "beta_sd": bsd,
        "beta_nodes": beta,
        "beta_weights": w,
        **({} if pit_bt is None else {"pit": pit_bt}),
    }
