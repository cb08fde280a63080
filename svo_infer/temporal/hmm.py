r"""SVO that changes over time: α_t as a hidden Markov chain on a grid (issue #13).

State. α_t takes values on G points ``α_1 < … < α_G`` of the prior's support (a uniform grid
with trapezoid cell weights ``w_g`` [rad]); the prior masses are ``π_g ∝ p_0(α_g) w_g``.
Densities [1/rad] are masses divided by ``w_g``.

Transition kernel (one ρ, τ per dataset), from step t to t + 1::

    T = (1 − ρ) K_τ + ρ 1 πᵀ

"stay/switch": with probability ρ the driver draws a fresh α from the prior, otherwise keeps it
(``K_0 = I``, O(G) per step); with ``τ > 0`` the kept α also moves by a random walk of scale
τ [rad/step], reflected at the support's ends (``K_τ`` a banded Gaussian kernel on the grid,
rows normalised with the cell weights). A gap of n steps between two scored actions (windows
with stride > 1, or dropped windows) uses ``T^n``; for τ = 0 it is closed form,
``ρ_n = 1 − (1 − ρ)^n``.

Emissions. The per-step log-likelihood of each recorded action given α (the first-action
scoring of :class:`~svo_infer.model.likelihood.LikelihoodSpec`): with the parts
``Q(α), L(α), dof`` of step t,
``log e_t(α, β) = β Q_t(α) + (dof/2) log β + ½ L_t(α) − (dof/2) log 2π``.

Inference. Scaled forward filtering and backward smoothing (Rabiner's scaling: every message
normalised, the log normalisers summed — exact, no underflow), batched over tracks, tracks of
different lengths padded at the end with zero log-emission (a neutral step). The track's log
marginal likelihood is the sum of the log normalisers; :func:`discrete_hmm_log_likelihood`
computes it with Pyro's :class:`pyro.distributions.DiscreteHMM` (tests check both agree to
1e-8). ρ is learned by maximising the summed log marginal likelihood over tracks
(:func:`fit_rho`: a bounded 1-D search, :func:`scipy.optimize.minimize_scalar` on logit ρ).

Rationality β. With a :class:`~svo_infer.model.likelihood.RationalityPrior` β is one per track,
shared by its steps. It is integrated by an outer quadrature: a two-stage trapezoid rule in
``log β`` (stage 1 over the Gamma prior's 1e-6…1 − 1e-6 quantiles; stage 2 re-grids the
region within 30 nats of the maximum of each track's β posterior). Per β node an HMM pass
gives the log marginal likelihood and the filtered/smoothed marginals; they are combined with
the posterior weights over β (for filtering at step t, the weights given the actions up to t).
Exact up to the β quadrature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from svo_infer.model.distributions import TruncatedNormal

__all__ = [
    "AlphaGrid",
    "alpha_grid",
    "HMMKernel",
    "HMMPosterior",
    "forward_backward",
    "discrete_hmm_log_likelihood",
    "fit_rho",
    "fit_rho_tau",
    "TAU_CANDIDATES",
    "beta_forward_backward",
    "summarise_marginals",
    "parse_hdi_set",
    "sample_paths",
]

_F64 = torch.float64
_LOG2PI = math.log(2 * math.pi)


# ---------------------------------------------------------------------------- grid
@dataclass
class AlphaGrid:
    """The α grid of the chain.

    points : (G,) α [rad], uniform on the prior's support, ends included
    weights : (G,) trapezoid cell weights [rad] (sum = support length)
    log_prior : (G,) log prior masses ``log π_g`` (logsumexp = 0)
    """

    points: torch.Tensor
    weights: torch.Tensor
    log_prior: torch.Tensor

    def __len__(self) -> int:
        return self.points.shape[0]

    @property
    def prior(self) -> torch.Tensor:
        """(G,) prior masses π."""
        return self.log_prior.exp()


def alpha_grid(
    prior: TruncatedNormal | None = None,
    size: int = 192,
    low: float | None = None,
    high: float | None = None,
) -> AlphaGrid:
    """A grid of ``size`` points on ``[low, high]`` with the prior's masses.

    Parameters
    ----------
    prior : scalar TruncatedNormal, or None for a uniform prior on ``[low, high]`` (default the
        package prior, :func:`~svo_infer.model.priors.default_prior`, when ``low``/``high`` are None too).
    size : G ≥ 2.
    low, high : support [rad] (default the prior's).
    """
    from svo_infer.model.priors import as_prior

    G = int(size)
    if G < 2:
        raise ValueError(f"alpha_grid: size must be ≥ 2, found {size!r}")
    if prior is None and low is not None and high is not None:
        lo, hi = float(low), float(high)
        logp = None
    else:
        prior = as_prior(prior, scalar=True, where="alpha_grid")
        lo = float(prior.low) if low is None else float(low)
        hi = float(prior.high) if high is None else float(high)
    pts = torch.linspace(lo, hi, G, dtype=_F64)
    w = torch.full((G,), (hi - lo) / (G - 1), dtype=_F64)
    w[0] = w[-1] = 0.5 * (hi - lo) / (G - 1)
    logp = torch.zeros(G, dtype=_F64) if prior is None else prior.log_density_inside(pts).to(_F64)
    logp = logp + w.log()
    return AlphaGrid(pts, w, logp - torch.logsumexp(logp, 0))


# ---------------------------------------------------------------------------- kernel
def _reflected_walk(grid: AlphaGrid, tau: float) -> torch.Tensor:
    """(G, G) row-stochastic random-walk kernel of scale τ, reflected at the support's ends."""
    a = grid.points
    lo, hi = float(a[0]), float(a[-1])
    W = hi - lo
    d = torch.zeros(len(a), len(a), dtype=_F64)
    for n in range(-3, 4):  # images of the reflection group (period 2W)
        for img in (a + 2 * n * W, 2 * lo - a + 2 * n * W):
            d = d + torch.exp(-0.5 * ((img[None, :] - a[:, None]) / tau) ** 2)
    k = d * grid.weights[None, :]
    return k / k.sum(-1, keepdim=True)


def _walk_of(grid: AlphaGrid, tau: float) -> torch.Tensor:
    """:func:`_reflected_walk`, memoised on the grid (a ρ search re-uses each τ's matrix)."""
    cache = grid.__dict__.setdefault("_walks", {})
    if tau not in cache:
        if len(cache) > 32:
            cache.clear()
        cache[tau] = _reflected_walk(grid, tau)
    return cache[tau]


class HMMKernel:
    """The transition ``T = (1 − ρ) K_τ + ρ 1 πᵀ`` on an :class:`AlphaGrid`.

    Parameters
    ----------
    grid : AlphaGrid (G points).
    rho : switch probability per step, float or 0-d tensor in (0, 1) (a tensor keeps autograd).
    tau : random-walk scale [rad/step] of the kept α (0: stay); a 0-d tensor that requires
        grad keeps autograd (for gradient learning or NUTS on τ).
    """

    def __init__(self, grid: AlphaGrid, rho, tau=0.0):
        self.grid = grid
        self.rho = torch.as_tensor(rho, dtype=_F64)
        tau_f = float(tau)
        if tau_f < 0 or not math.isfinite(tau_f):
            raise ValueError(f"HMMKernel: tau must be ≥ 0, found {tau!r}")
        self.tau = tau_f
        if isinstance(tau, torch.Tensor) and tau.requires_grad:  # keep the graph (no memo)
            self.tau = tau
            self.walk = _reflected_walk(grid, tau)
        else:
            self.walk = None if tau_f == 0 else _walk_of(grid, tau_f)

    def rho_n(self, n: torch.Tensor) -> torch.Tensor:
        """Switch probability over n steps (τ = 0): ``1 − (1 − ρ)^n``."""
        return 1 - (1 - self.rho) ** n

    def matrix(self) -> torch.Tensor:
        """(G, G) dense ``T[i, j] = P(α_{t+1} = α_j | α_t = α_i)``."""
        G = len(self.grid)
        K = torch.eye(G, dtype=_F64) if self.walk is None else self.walk
        return (1 - self.rho) * K + self.rho * self.grid.prior[None, :].expand(G, G)

    def predict(self, f: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        """``f T^n`` for row vectors f (B, G); n (B,) integer gaps ≥ 1."""
        pi = self.grid.prior
        if self.walk is None:
            r = self.rho_n(n.to(_F64))[:, None]
            return (1 - r) * f + r * pi * f.sum(-1, keepdim=True)
        if bool((n != 1).any()):
            raise ValueError("HMMKernel: gaps of more than one step need tau = 0")
        return (1 - self.rho) * (f @ self.walk) + self.rho * pi * f.sum(-1, keepdim=True)

    def back(self, v: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        """``T^n v`` for column vectors v (B, G); n (B,) gaps."""
        pi = self.grid.prior
        if self.walk is None:
            r = self.rho_n(n.to(_F64))[:, None]
            return (1 - r) * v + r * (v * pi).sum(-1, keepdim=True)
        if bool((n != 1).any()):
            raise ValueError("HMMKernel: gaps of more than one step need tau = 0")
        return (1 - self.rho) * (v @ self.walk.T) + self.rho * (v * pi).sum(-1, keepdim=True)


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


def forward_backward(
    log_emission, kernel: HMMKernel, mask=None, gaps=None, smooth: bool = True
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

    Returns
    -------
    HMMPosterior
    """
    le, m, n = _prep(log_emission, mask, gaps)
    B, T, G = le.shape
    mx = le.max(-1, keepdim=True).values
    mx = torch.where(torch.isfinite(mx), mx, torch.zeros_like(mx))
    e = torch.exp(le - mx)  # (B, T, G) in [0, 1]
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


# ---------------------------------------------------------------------------- learning ρ
def _logit(p):
    return math.log(p) - math.log1p(-p)


def fit_rho(loglik_of_rho, bounds=(1e-6, 0.5), xatol: float = 1e-4) -> dict:
    """ρ maximising a summed log marginal likelihood, by a bounded 1-D search on logit ρ.

    Parameters
    ----------
    loglik_of_rho : callable ρ (float) → summed track log marginal likelihood [nats].
    bounds : (ρ_min, ρ_max) in (0, 1).
    xatol : tolerance on logit ρ.

    Returns
    -------
    dict ``rho``, ``loglik`` (at ρ), ``at_bound`` (the optimum sits at a bound), ``nfev``.
    """
    from scipy.optimize import minimize_scalar

    lo, hi = (_logit(float(b)) for b in bounds)
    res = minimize_scalar(
        lambda x: -float(loglik_of_rho(1 / (1 + math.exp(-x)))),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": xatol},
    )
    x = float(res.x)
    rho = 1 / (1 + math.exp(-x))
    # the bounded search never evaluates the bounds; compare them explicitly
    cand = [(rho, -float(res.fun))]
    for b in bounds:
        cand.append((float(b), float(loglik_of_rho(float(b)))))
    best = max(cand, key=lambda c: c[1])
    at_bound = best[0] in (float(bounds[0]), float(bounds[1])) or min(x - lo, hi - x) < 10 * xatol
    return {
        "rho": best[0],
        "loglik": best[1],
        "at_bound": bool(at_bound),
        "nfev": int(res.nfev) + 2,
    }


TAU_CANDIDATES = (0.0, 0.01, 0.02, 0.04, 0.08, 0.16)  # [rad/step] the search grid of fit_rho_tau


def fit_rho_tau(loglik_of, taus=TAU_CANDIDATES, rho_bounds=(1e-6, 0.5), xatol: float = 1e-4) -> dict:
    """(ρ, τ) maximising a summed log marginal likelihood: ρ by :func:`fit_rho` at each τ of
    ``taus`` [rad/step], then τ refined by a bounded search on log τ between the best grid
    value's neighbours (ρ re-fitted at each τ).

    Parameters
    ----------
    loglik_of : callable (ρ, τ) → summed track log marginal likelihood [nats].
    taus : increasing τ grid [rad/step]; 0 (no random walk) may be one of them.

    Returns
    -------
    dict ``rho``, ``tau``, ``loglik``, ``at_bound`` (ρ or τ at an end of its range), ``nfev``,
    ``profile`` (list of (τ, ρ̂(τ), loglik) over the grid).
    """
    from scipy.optimize import minimize_scalar

    taus = [float(t) for t in taus]
    if not taus or any(t < 0 for t in taus) or sorted(taus) != taus:
        raise ValueError(f"fit_rho_tau: taus must be an increasing list of values ≥ 0, found {taus!r}")
    nfev = 0
    cache: dict[float, dict] = {}

    def at(t):
        nonlocal nfev
        if t not in cache:
            f = fit_rho(lambda r: loglik_of(r, t), bounds=rho_bounds, xatol=xatol)
            nfev += f["nfev"]
            cache[t] = f
        return cache[t]

    prof = [(t, at(t)["rho"], at(t)["loglik"]) for t in taus]
    k = max(range(len(taus)), key=lambda i: prof[i][2])
    best_t = taus[k]
    if len(taus) > 1:
        lo = taus[k - 1] if k > 0 else taus[0]
        hi = taus[k + 1] if k + 1 < len(taus) else taus[-1]
        lo = max(lo, 1e-4)  # log scale: the τ = 0 end stands for "no walk" and is already scored
        if hi > lo:
            res = minimize_scalar(lambda x: -at(math.exp(x))["loglik"], bounds=(math.log(lo), math.log(hi)),
                                  method="bounded", options={"xatol": 0.05})
            t = math.exp(float(res.x))
            if at(t)["loglik"] > at(best_t)["loglik"]:
                best_t = t
    f = at(best_t)
    at_bound = f["at_bound"] or (len(taus) > 1 and best_t >= taus[-1] * (1 - 1e-9) and taus[-1] > 0)
    return {"rho": f["rho"], "tau": best_t, "loglik": f["loglik"], "at_bound": bool(at_bound),
            "nfev": nfev, "profile": prof}


# ---------------------------------------------------------------------------- β quadrature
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

    Returns
    -------
    dict ``filtered, smoothed`` (B, T, G) masses, ``loglik`` (B,) [nats], ``beta_mean, beta_sd``
    (B,) posterior moments of β given the whole track, ``beta_nodes`` (B, K), ``beta_weights``
    (B, K) posterior weights.
    """
    from scipy.stats import gamma as gamma_law

    Q, L = torch.as_tensor(Q, dtype=_F64), torch.as_tensor(L, dtype=_F64)
    dof = torch.as_tensor(dof, dtype=_F64)
    B, T, G = Q.shape
    a, r = float(rationality.shape), float(rationality.rate)
    K = int(n_beta)
    m = (
        torch.ones(B, T, dtype=torch.bool)
        if mask is None
        else torch.as_tensor(mask, dtype=torch.bool)
    )
    mk = m[:, None].expand(B, K, T).reshape(B * K, T)
    nk = None if gaps is None else torch.as_tensor(gaps)[:, None].expand(B, K, T).reshape(B * K, T)

    def log_prior_u(u):  # log density of u = log β under Gamma(a, r)
        return a * math.log(r) - math.lgamma(a) + a * u - r * torch.exp(u)

    def run(u, do_smooth):
        le = _parts_emission(Q, L, dof, torch.exp(u)).reshape(B * K, T, G)
        return forward_backward(le, kernel, mk, nk, smooth=do_smooth)

    lo = torch.full((B,), math.log(gamma_law.ppf(1e-6, a, scale=1 / r)), dtype=_F64)
    hi = torch.full((B,), math.log(gamma_law.ppf(1 - 1e-6, a, scale=1 / r)), dtype=_F64)
    u1, lw1 = _beta_nodes(lo, hi, K)
    with torch.no_grad():
        lp1 = run(u1, False).loglik.reshape(B, K) + log_prior_u(u1)
    keep = lp1 > lp1.max(-1, keepdim=True).values - 30.0
    idx = torch.arange(K)
    first = torch.where(keep, idx, K).min(-1).values
    last = torch.where(keep, idx, -1).max(-1).values
    lo2 = u1.gather(1, (first - 1).clamp(min=0)[:, None])[:, 0]
    hi2 = u1.gather(1, (last + 1).clamp(max=K - 1)[:, None])[:, 0]
    u, lw = _beta_nodes(lo2, hi2, K)
    post = run(u, smooth)
    ll = post.loglik.reshape(B, K)
    base = lw + log_prior_u(u)  # (B, K) prior quadrature weights in log β
    logw = base + ll
    loglik = torch.logsumexp(logw, -1)
    w = torch.softmax(logw, -1)
    # filtered: β weights given the actions up to t
    cum = post.log_norm.reshape(B, K, T).cumsum(-1)
    wt = torch.softmax(base[..., None] + cum, 1)  # (B, K, T)
    filtered = (wt[..., None] * post.filtered.reshape(B, K, T, G)).sum(1)
    smoothed = None
    if smooth:
        smoothed = (w[..., None, None] * post.smoothed.reshape(B, K, T, G)).sum(1)
    beta = torch.exp(u)
    bm = (w * beta).sum(-1)
    bsd = ((w * (beta - bm[:, None]) ** 2).sum(-1)).clamp(min=0).sqrt()
    return {
        "filtered": filtered,
        "smoothed": smoothed,
        "loglik": loglik,
        "beta_mean": bm,
        "beta_sd": bsd,
        "beta_nodes": beta,
        "beta_weights": w,
    }


# ---------------------------------------------------------------------------- summaries
def _intervals(sel: np.ndarray, pts: np.ndarray) -> list[tuple[float, float]]:
    out, i, G = [], 0, len(sel)
    while i < G:
        if sel[i]:
            j = i
            while j + 1 < G and sel[j + 1]:
                j += 1
            out.append((float(pts[i]), float(pts[j])))
            i = j + 1
        else:
            i += 1
    return out


def _modes(dens: np.ndarray, mass: np.ndarray, pts: np.ndarray, share: float):
    """Local maxima of a density on the grid and the mass of each one's basin (split at the
    lowest point between neighbouring maxima); those holding ≥ ``share``."""
    G = len(dens)
    left = np.r_[-np.inf, dens[:-1]]
    right = np.r_[dens[1:], -np.inf]
    peaks = np.flatnonzero((dens > left) & (dens >= right))
    if len(peaks) == 0:
        peaks = np.array([int(np.argmax(dens))])
    cuts = [0]
    for p, q in zip(peaks[:-1], peaks[1:], strict=True):
        cuts.append(int(p + np.argmin(dens[p : q + 1])))
    cuts.append(G)
    masses = np.array([mass[cuts[k] : cuts[k + 1]].sum() for k in range(len(peaks))])
    masses = masses / masses.sum()
    keep = masses >= share
    return pts[peaks[keep]], masses[keep]


def parse_hdi_set(text: str) -> list[tuple[float, float]]:
    """The intervals of an ``hdi_set`` string (``"[a, b] ∪ [c, d]"`` [rad]) as (low, high) pairs."""
    out = []
    for part in str(text).split("∪"):
        part = part.strip()
        if not (part.startswith("[") and part.endswith("]")):
            raise ValueError(f"parse_hdi_set: not an HDI set: {text!r}")
        a, b = (float(v) for v in part[1:-1].split(","))
        out.append((a, b))
    return out


def summarise_marginals(
    mass, grid: AlphaGrid, hdi_prob: float = 0.9, mode_share: float = 0.1
) -> dict:
    """Summaries of grid marginals.

    Parameters
    ----------
    mass : (R, G) probability masses on the grid.
    grid : AlphaGrid.
    hdi_prob : probability of the highest-density set (the smallest union of grid cells of
        highest density holding ≥ ``hdi_prob``; reported as intervals between grid points).
    mode_share : a mode is reported when its basin holds at least this share.

    Returns
    -------
    dict of (R,) arrays ``mean, sd, map`` [rad], ``hdi_low, hdi_high`` [rad] (the HDI set's
    outer envelope), ``hdi_set`` (str, e.g. ``"[-0.10, 0.32] ∪ [1.40, 1.85]"`` [rad]),
    ``hdi_n`` (number of intervals), ``n_modes``, ``modes`` (str ``"α (share); …"``), and
    ``mode_points`` / ``mode_masses`` (lists of arrays).
    """
    p = np.asarray(mass, np.float64)
    pts = grid.points.numpy()
    w = grid.weights.numpy()
    p = p / p.sum(-1, keepdims=True)
    dens = p / w
    mean = p @ pts
    sd = np.sqrt(np.clip(p @ pts**2 - mean**2, 0, None))
    out = {"mean": mean, "sd": sd, "map": pts[np.argmax(dens, -1)]}
    lows, highs, sets, nint, nm, mstr, mp, mm = [], [], [], [], [], [], [], []
    for i in range(len(p)):
        order = np.argsort(-dens[i], kind="stable")
        cum = np.cumsum(p[i][order])
        k = int(np.searchsorted(cum, hdi_prob - 1e-12)) + 1
        sel = np.zeros(len(pts), bool)
        sel[order[:k]] = True
        iv = _intervals(sel, pts)
        lows.append(iv[0][0])
        highs.append(iv[-1][1])
        sets.append(" ∪ ".join(f"[{a:.3f}, {b:.3f}]" for a, b in iv))
        nint.append(len(iv))
        mpts, mmass = _modes(dens[i], p[i], pts, mode_share)
        nm.append(len(mpts))
        mstr.append("; ".join(f"{a:.3f} ({s:.2f})" for a, s in zip(mpts, mmass, strict=True)))
        mp.append(mpts)
        mm.append(mmass)
    out.update(
        hdi_low=np.array(lows),
        hdi_high=np.array(highs),
        hdi_set=np.array(sets, dtype=object),
        hdi_n=np.array(nint),
        n_modes=np.array(nm),
        modes=np.array(mstr, dtype=object),
        mode_points=mp,
        mode_masses=mm,
    )
    return out


# ---------------------------------------------------------------------------- simulation
def sample_paths(kernel: HMMKernel, n_tracks: int, length: int, generator=None) -> torch.Tensor:
    """Grid indices (n_tracks, length) of α paths drawn from the chain (α_0 ~ π, then T)."""
    mat = kernel.matrix().detach()
    s = torch.multinomial(kernel.grid.prior.expand(n_tracks, -1), 1, generator=generator)[:, 0]
    out = [s]
    for _ in range(1, int(length)):
        s = torch.multinomial(mat[s], 1, generator=generator)[:, 0]
        out.append(s)
    return torch.stack(out, 1)


# ---------------------------------------------------------------------------- tracks
def _meta(wins):
    import pandas as pd

    return pd.DataFrame(
        {
            "recording": np.asarray(wins.recording).astype(str),
            "vehicle_id": np.asarray(wins.vehicle_id),
            "start_frame": np.asarray(wins.start_frame),
            "end_frame": np.asarray(wins.end_frame),
            "t_end": np.asarray(wins.t_end, np.float64),
        }
    )


def track_hmm(
    wins,
    lik,
    seqs,
    prior: TruncatedNormal,
    *,
    rho=None,
    tau: float = 0.0,
    hdi_prob: float = 0.9,
    grid_size: int = 192,
    mode_share: float = 0.1,
    n_beta: int = 48,
    rho_bounds=(1e-6, 0.5),
    n_draws: int = 1000,
    seed: int = 0,
):
    """The ``update="hmm"`` rule of :func:`~svo_infer.temporal.sequential.track_windows`.

    Parameters
    ----------
    wins : :class:`~svo_infer.data.Windows` (N windows; stride-1 windows of each track, so that
        window k's first action is the track's action k).
    lik : first-action :class:`~svo_infer.model.likelihood.WindowLikelihood` of ``wins``.
    seqs : list of (T_b,) window indices per track in time order.
    prior : scalar TruncatedNormal, the law of α_0 and of every switch.
    rho : switch probability per step, or None to learn it (:func:`fit_rho`).
    tau : random-walk scale [rad/step] (0: stay/switch only; None: learned with ρ by
        :func:`fit_rho_tau`, which needs ``rho=None``).
    hdi_prob, mode_share : see :func:`summarise_marginals`.
    grid_size : G.
    n_beta : β nodes per stage (with a rationality prior).
    rho_bounds : search interval of ρ.
    n_draws : iid draws per row from the smoothed marginal (the result's ``posterior``).
    seed : for those draws.

    Returns
    -------
    table (DataFrame in window order), marginals (dict), posterior (Posterior)
    """
    import pandas as pd

    from svo_infer.infer.grid import grid_draws
    from svo_infer.infer.posterior import Posterior

    if getattr(lik, "scoring", None) != "first-action":
        raise ValueError(
            "track: update='hmm' needs a first-action likelihood (each step's emission is the "
            "likelihood of that step's new action): use LikelihoodSpec(scoring='first-action'); "
            f"found scoring={getattr(lik, 'scoring', None)!r}"
        )
    grid = alpha_grid(prior, grid_size)
    G = len(grid)
    N = len(wins)
    parts = lik.parts()
    a = grid.points[:, None].expand(G, N)
    with torch.no_grad():
        q = parts.data(a, with_grad=False).T  # (N, G)
        ld = parts.logdet(a, with_grad=False).T
    dof = torch.as_tensor(parts.dof, dtype=_F64).expand(N)
    B, T = len(seqs), max(len(s) for s in seqs)
    idx = torch.zeros(B, T, dtype=torch.long)
    mask = torch.zeros(B, T, dtype=torch.bool)
    gaps = torch.ones(B, T, dtype=torch.long)
    t_end = np.asarray(wins.t_end, np.float64)
    for b, s in enumerate(seqs):
        idx[b, : len(s)] = torch.as_tensor(np.array(s, np.int64))
        mask[b, : len(s)] = True
        if len(s) > 1:
            gaps[b, 1 : len(s)] = torch.as_tensor(
                np.maximum(np.rint(np.diff(t_end[s]) / wins.dt), 1).astype(np.int64)
            )
    if (tau is None or tau > 0) and bool((gaps[mask] != 1).any()):
        raise ValueError("track: update='hmm' with tau > 0 (or learned) needs stride-1 windows without gaps")
    if tau is not None and not (math.isfinite(float(tau)) and float(tau) >= 0):
        raise ValueError(f"track: tau must be ≥ 0 [rad/step] or None (learned), found {tau!r}")
    Q, L, D = q[idx], ld[idx], dof[idx]
    rat = getattr(lik, "rationality", None)

    def run(r, smooth, t=None):
        k = HMMKernel(grid, r, tau_v if t is None else t)
        if rat is None:
            le = Q + 0.5 * L - 0.5 * D[..., None] * _LOG2PI
            p = forward_backward(le, k, mask, gaps, smooth=smooth)
            return {"filtered": p.filtered, "smoothed": p.smoothed, "loglik": p.loglik}
        return beta_forward_backward(Q, L, D, k, rat, mask, gaps, n_beta=n_beta, smooth=smooth)

    fit = None
    tau_v = None if tau is None else float(tau)
    if tau is None:
        if rho is not None:
            raise ValueError("track: learning tau (tau=None) needs rho=None too (they are fitted jointly)")
        with torch.no_grad():
            fit = fit_rho_tau(lambda r, t: float(run(r, False, t)["loglik"].sum()), rho_bounds=rho_bounds)
        rho_v, tau_v = fit["rho"], fit["tau"]
    elif rho is None:
        with torch.no_grad():
            fit = fit_rho(lambda r: float(run(r, False)["loglik"].sum()), bounds=rho_bounds)
        rho_v = fit["rho"]
    else:
        rho_v = float(rho)
        if not 0.0 <= rho_v <= 1.0:
            raise ValueError(f"track: rho must lie in [0, 1], found {rho!r}")
    with torch.no_grad():
        res = run(rho_v, True)
    rows = idx[mask]  # window index of each (track, step)
    filt = res["filtered"][mask].numpy()
    smooth = res["smoothed"][mask].numpy()
    order = np.argsort(rows.numpy())
    filt, smooth = filt[order], smooth[order]  # window order
    track_of = torch.arange(B)[:, None].expand(B, T)[mask].numpy()[order]
    step_of = torch.arange(T)[None, :].expand(B, T)[mask].numpy()[order]
    ss = summarise_marginals(smooth, grid, hdi_prob, mode_share)
    fs = summarise_marginals(filt, grid, hdi_prob, mode_share)
    tab = _meta(wins)
    tab["step"] = step_of
    # the scored (first) action of a window is at its first frame
    tab["t_action"] = t_end - (int(wins.actions.shape[1])) * float(wins.dt)
    for k in ("mean", "sd", "hdi_low", "hdi_high"):
        tab[k] = ss[k]
    tab["mean_deg"] = np.degrees(ss["mean"])
    tab["sd_deg"] = np.degrees(ss["sd"])
    tab["hdi_low_deg"], tab["hdi_high_deg"] = np.degrees(ss["hdi_low"]), np.degrees(ss["hdi_high"])
    tab["r_hat"] = np.nan  # exact quadrature: no chains
    tab["ess_bulk"] = tab["ess_tail"] = np.nan
    tab["divergences"] = 0
    tab["map"] = ss["map"]
    tab["hdi_set"] = ss["hdi_set"]
    tab["hdi_n"] = ss["hdi_n"]
    tab["n_modes"] = ss["n_modes"]
    tab["modes"] = ss["modes"]
    for k in ("mean", "sd", "map", "hdi_low", "hdi_high", "hdi_set", "n_modes", "modes"):
        tab[f"filt_{k}"] = fs[k]
    ll = res["loglik"].numpy()
    tab["track_loglik"] = ll[track_of]
    if rat is not None:
        tab["beta_mean"] = res["beta_mean"].numpy()[track_of]
        tab["beta_sd"] = res["beta_sd"].numpy()[track_of]
    tab["rho"] = rho_v
    tab["tau"] = tau_v
    tab["prior_loc"], tab["prior_scale"] = float(prior.loc), float(prior.scale)
    tab["prior_clamped"] = False
    tab["sampler"] = "hmm-grid"
    tab["_row"] = np.arange(N)
    w = grid.weights.numpy()
    marg = {
        "grid": grid.points.numpy(),
        "weights": w,
        "filtered": filt / w,
        "smoothed": smooth / w,
        "smoothed_modes": ss["mode_points"],
        "smoothed_mode_masses": ss["mode_masses"],
        "filtered_modes": fs["mode_points"],
        "filtered_mode_masses": fs["mode_masses"],
    }
    attrs = {
        "rho": rho_v,
        "tau": tau_v,
        "rho_learned": rho is None,
        "tau_learned": tau is None,
        "tau_profile": None if tau is not None else fit["profile"],
        "rho_at_bound": None if fit is None else fit["at_bound"],
        "rho_bounds": tuple(rho_bounds),
        "loglik": {
            f"{tab['recording'][s[0]]}/{tab['vehicle_id'][s[0]]}": float(ll[b])
            for b, s in enumerate(seqs)
        },
        "loglik_total": float(ll.sum()),
        "grid_size": G,
        "mode_share": float(mode_share),
        "rationality": None if rat is None else rat.to_dict(),
        "rho_method": ("fit_rho_tau: fit_rho per tau on TAU_CANDIDATES, then bounded search on log tau"
                       if tau is None else "scipy.optimize.minimize_scalar(bounded) on logit rho")
        if rho is None
        else "given",
    }
    gen = torch.Generator().manual_seed(int(seed))
    pts = grid.points[None].expand(N, G)
    draws = grid_draws(pts, torch.as_tensor(smooth / w), 2 * int(n_draws), gen).numpy()
    draws = draws.T.reshape(2, int(n_draws), N)
    post = Posterior(
        draws,
        _meta(wins),
        {},
        None,
        {
            "loc": np.full(N, float(prior.loc)),
            "scale": np.full(N, float(prior.scale)),
            "low": np.full(N, float(prior.low)),
            "high": np.full(N, float(prior.high)),
        },
        "hmm",
        (ss["mean"], ss["sd"]),
        {},
        {"update": "hmm"},
        grid=(pts.numpy(), smooth / w),
    )
    return pd.DataFrame(tab), marg, attrs, post
