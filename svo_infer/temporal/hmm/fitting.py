"""The switch probability ρ (and random-walk scale τ) by maximum marginal likelihood."""

from __future__ import annotations

import math

__all__ = ["fit_rho", "fit_rho_tau", "TAU_CANDIDATES"]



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
