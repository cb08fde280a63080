r"""The prior on the switch probability ρ and ρ integrated out on a grid (see :mod:`svo_infer.temporal.hmm`).

Prior. :class:`SwitchPrior` states how often a driver changes SVO, in seconds: with probability
``mass`` the mean time between switches lies in ``every = (T_lo, T_hi)`` [s] (default 10–60 s,
90 %). A switch process of rate λ [1/s] seen every ``dt`` seconds switches at a step with
probability ``ρ = 1 − exp(−λ dt)``, so the statement is a central interval of ρ,
``[1 − exp(−dt/T_hi), 1 − exp(−dt/T_lo)]`` (at 5 Hz, dt = 0.2 s: [0.0033, 0.0198] per step);
the prior is the Beta(a, b) law on ρ whose ``(1 − mass)/2`` and ``(1 + mass)/2`` quantiles are
those two values (:meth:`SwitchPrior.beta`; at 5 Hz a = 3.78, b = 370). A Beta prior with
a > 1 has zero density at ρ = 0: one track without a switch no longer drives ρ to 0.

Integration. ρ is shared by the tracks of a dataset. Its posterior
``p(ρ | D) ∝ p(ρ) Π_b p(D_b | ρ)`` is tabulated on a grid uniform in ``u = logit ρ``
(:func:`rho_nodes`: stage 1 over the search bounds, stage 2 re-gridded on the region within 20
nats of stage 1's maximum; trapezoid weights with the Jacobian ``ρ(1 − ρ)``; nodes holding
< 1e-10 of every weight skipped), and the α
marginals are mixtures over the nodes: smoothed ``Σ_k p(ρ_k | D) p(α_t | D_b, ρ_k)``;
filtered with the weights ``p(ρ_k | D_{−b}, D_{b, ≤t})`` (the other tracks in full, this
track up to t). Exact up to the ρ quadrature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SwitchPrior", "rho_nodes", "rho_summary", "integrate_rho"]


def _logit(p):
    return np.log(p) - np.log1p(-p)


@dataclass(frozen=True)
class SwitchPrior:
    """Beta prior on the per-step switch probability ρ of :class:`~svo_infer.temporal.updates.HMM`,
    stated as how often a driver changes SVO.

    every : (T_lo, T_hi) [s], 0 < T_lo < T_hi: the central ``mass`` interval of the mean time
        between switches (default a change about once per 10–60 s).
    mass : prior probability of that interval, in (0, 1).
    """

    every: tuple[float, float] = (10.0, 60.0)
    mass: float = 0.9

    def __post_init__(self):
        try:
            lo, hi = (float(v) for v in self.every)
        except (TypeError, ValueError):
            raise ValueError(f"SwitchPrior: every must be (T_lo, T_hi) in seconds, found {self.every!r}") from None
        if not (0 < lo < hi < math.inf):
            raise ValueError(f"SwitchPrior: every = (T_lo, T_hi) needs 0 < T_lo < T_hi < inf [s], found {self.every!r}")
        object.__setattr__(self, "every", (lo, hi))
        m = float(self.mass)
        if not 0.0 < m < 1.0:
            raise ValueError(f"SwitchPrior: mass must lie in (0, 1), found {self.mass!r}")

    def interval(self, dt: float) -> tuple[float, float]:
        """The central interval of ρ per step of ``dt`` seconds: ``1 − exp(−dt/T)``."""
        dt = float(dt)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"SwitchPrior: the step dt must be > 0 [s], found {dt!r}")
        return (-math.expm1(-dt / self.every[1]), -math.expm1(-dt / self.every[0]))

    def beta(self, dt: float) -> tuple[float, float]:
        """(a, b) of the Beta law on ρ with the quantiles ``(1 ∓ mass)/2`` at :meth:`interval`."""
        return _beta_from_quantiles(*self.interval(dt), float(self.mass))

    def log_density(self, rho, dt: float):
        """log Beta(a, b) density of ρ (array) [per unit ρ]."""
        from scipy.stats import beta as beta_law

        a, b = self.beta(dt)
        return beta_law.logpdf(np.asarray(rho, np.float64), a, b)

    def to_dict(self, dt: float | None = None) -> dict:
        out = {"every_s": list(self.every), "mass": float(self.mass)}
        if dt is not None:
            a, b = self.beta(dt)
            lo, hi = self.interval(dt)
            out.update(dt=float(dt), beta_a=a, beta_b=b, rho_interval=[lo, hi])
        return out


def _beta_from_quantiles(q_lo: float, q_hi: float, mass: float) -> tuple[float, float]:
    """(a, b) with Beta.cdf(q_lo) = (1 − mass)/2 and Beta.cdf(q_hi) = (1 + mass)/2."""
    from scipy.optimize import root
    from scipy.stats import beta as beta_law
    from scipy.stats import norm

    p_lo, p_hi = 0.5 * (1 - mass), 0.5 * (1 + mass)
    # start: a normal law on logit ρ with those quantiles, matched to a Beta by its moments
    z = norm.ppf(p_hi)
    m = 0.5 * (_logit(q_lo) + _logit(q_hi))
    s = (_logit(q_hi) - _logit(q_lo)) / (2 * z)
    mu = 1 / (1 + math.exp(-m))
    var = (mu * (1 - mu) * s) ** 2
    k = max(mu * (1 - mu) / var - 1, 2.0)

    def f(x):
        a, b = np.exp(x)
        return [beta_law.cdf(q_lo, a, b) - p_lo, beta_law.cdf(q_hi, a, b) - p_hi]

    sol = root(f, np.log([mu * k, (1 - mu) * k]), method="hybr", options={"xtol": 1e-12})
    a, b = (float(v) for v in np.exp(sol.x))
    if not sol.success or max(abs(v) for v in f(sol.x)) > 1e-8:
        raise ValueError(f"SwitchPrior: no Beta law has the quantiles {q_lo:.4g}, {q_hi:.4g} at "
                         f"{p_lo:g}, {p_hi:g} ({sol.message})")
    return a, b


def rho_nodes(lo: float, hi: float, K: int):
    """K nodes of ρ uniform in logit ρ on [lo, hi] ⊂ (0, 1) and log trapezoid weights of dρ
    (the Jacobian ``ρ(1 − ρ)`` included)."""
    u = np.linspace(_logit(lo), _logit(hi), int(K))
    h = (u[-1] - u[0]) / (K - 1)
    w = np.full(K, h)
    w[0] = w[-1] = 0.5 * h
    rho = 1 / (1 + np.exp(-u))
    return rho, np.log(w) + np.log(rho) + np.log1p(-rho)


def rho_summary(rho: np.ndarray, log_density: np.ndarray, prob: float = 0.9, n_fine: int = 4000) -> dict:
    """Posterior summaries of ρ from nodes (K,) uniform in ``u = logit ρ`` and the unnormalised
    log posterior density of u there (K,): ``rho`` (the median), ``rho_mean``, ``rho_low,
    rho_high`` (equal-tailed ``prob`` interval). The log density is interpolated by a cubic
    spline in u onto ``n_fine`` points and integrated by the trapezoid rule."""
    from scipy.interpolate import CubicSpline

    u = _logit(np.asarray(rho, np.float64))
    lp = np.asarray(log_density, np.float64)
    uf = np.linspace(u[0], u[-1], int(n_fine))
    lf = CubicSpline(u, lp - lp.max())(uf)
    d = np.exp(lf - lf.max())
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (d[1:] + d[:-1]) * np.diff(uf))])
    cdf /= cdf[-1]
    rf = 1 / (1 + np.exp(-uf))
    q = lambda p: float(1 / (1 + np.exp(-np.interp(p, cdf, uf))))  # noqa: E731
    dr = d * rf
    mean = float(np.sum(0.5 * (dr[1:] + dr[:-1]) * np.diff(uf)) / np.sum(0.5 * (d[1:] + d[:-1]) * np.diff(uf)))
    return {"rho": q(0.5), "rho_mean": mean, "rho_low": q(0.5 * (1 - prob)), "rho_high": q(0.5 * (1 + prob))}


def integrate_rho(run, log_prior, bounds=(1e-6, 0.5), n_rho: tuple[int, int] = (12, 32), window: float = 20.0,
                  prob: float = 0.9) -> dict:
    """The α marginals with ρ integrated out on a two-stage logit grid.

    Parameters
    ----------
    run : callable (ρ, smooth: bool, pit: bool) → dict with ``loglik`` (B,), ``cum_loglik``
        (B, T), ``filtered`` (B, T, G) and, with ``smooth``, ``smoothed`` (B, T, G), optionally
        ``beta_mean, beta_sd`` (B,), and with ``pit`` also ``pit`` (B, T) (tensors).
    log_prior : callable ρ (K,) array → log prior density of ρ (K,).
    bounds : ρ range of stage 1, in (0, 1).
    n_rho : nodes of stage 1 and stage 2.
    window : stage 2 covers the stage-1 nodes within this many nats of the maximum (and one more
        on each side).
    prob : probability of the reported ρ interval.

    Returns
    -------
    dict: ``run``'s keys mixed over ρ (``loglik`` (B,) becomes ``log ∫ p(D_b | ρ) p(ρ) dρ``),
    ``loglik_total`` (``log ∫ Π_b p(D_b | ρ) p(ρ) dρ``), ``rho_nodes, rho_weights`` (K,), the
    :func:`rho_summary` keys, ``at_bound`` (the bounds cut the posterior: a node at an end of
    ``bounds`` holds ≥ 1e-6), ``nfev``.
    """
    import torch

    lo, hi = (float(b) for b in bounds)
    if not 0 < lo < hi < 1:
        raise ValueError(f"integrate_rho: bounds must satisfy 0 < lo < hi < 1, found {bounds!r}")
    k1, k2 = (int(k) for k in n_rho)

    def evid(nodes):
        out = [run(float(r), False, False) for r in nodes]
        return (np.stack([o["loglik"].numpy() for o in out]), np.stack([o["cum_loglik"].numpy() for o in out]))

    r1, lw1 = rho_nodes(lo, hi, k1)
    ll1, _ = evid(r1)
    lp1 = ll1.sum(-1) + log_prior(r1)
    keep = np.flatnonzero(lp1 > lp1.max() - window)
    i0, i1 = max(int(keep[0]) - 1, 0), min(int(keep[-1]) + 1, k1 - 1)
    rho, lw = rho_nodes(float(r1[i0]), float(r1[i1]), k2)
    ll, cum = evid(rho)  # (K, B), (K, B, T)
    base = lw + log_prior(rho)  # (K,) log prior quadrature weights of dρ
    tot = ll.sum(-1)
    logw = base + tot
    w = np.exp(logw - logw.max())
    w /= w.sum()
    # filtered: ρ weighted by the other tracks in full and this track up to t
    lf = (base + tot)[:, None, None] - ll[..., None] + cum  # (K, B, T)
    wf = np.exp(lf - lf.max(0, keepdims=True))
    wf /= wf.sum(0, keepdims=True)
    acc: dict = {}
    used = 0
    for k in range(len(rho)):
        if w[k] < 1e-10 and wf[k].max() < 1e-10:
            continue
        used += 1
        o = run(float(rho[k]), True, bool(w[k] >= 1e-10))
        wk = torch.as_tensor(wf[k], dtype=o["filtered"].dtype)[..., None]
        parts = {"filtered": wk * o["filtered"], "smoothed": w[k] * o["smoothed"]}
        if "pit" in o and w[k] >= 1e-10:
            parts["pit"] = w[k] * o["pit"]
        if "beta_mean" in o:
            parts["beta_mean"] = w[k] * o["beta_mean"]
            parts["beta_m2"] = w[k] * (o["beta_sd"] ** 2 + o["beta_mean"] ** 2)
        for key, v in parts.items():
            acc[key] = v if key not in acc else acc[key] + v
    if "beta_mean" in acc:
        acc["beta_sd"] = (acc.pop("beta_m2") - acc["beta_mean"] ** 2).clamp(min=0).sqrt()

    def lse(x, axis=0):
        m = x.max(axis)
        return m + np.log(np.exp(x - np.expand_dims(m, axis)).sum(axis))

    acc["loglik"] = torch.as_tensor(lse(base[:, None] + ll), dtype=torch.float64)
    acc["loglik_total"] = float(lse(logw))
    jac = np.log(rho) + np.log1p(-rho)
    acc.update(rho_summary(rho, log_prior(rho) + jac + tot, prob))
    # the bounds cut the posterior: stage 2 reaches a bound and its end node holds ≥ 1e-6
    at_bound = (i0 == 0 and w[0] >= 1e-6) or (i1 == k1 - 1 and w[-1] >= 1e-6)
    acc.update(rho_nodes=rho, rho_weights=w, at_bound=bool(at_bound), nfev=k1 + k2 + used)
    return acc
