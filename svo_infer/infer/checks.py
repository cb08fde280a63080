r"""What the data say about the model and what they cannot say: posterior predictive PITs of the
recorded actions and windows whose α has no identified sign.

Posterior predictive PIT
------------------------
The Laplace likelihood of a window (:class:`~svo_infer.model.likelihood.LikelihoodParts`) is
``log P(u | α, β) = β Q(α) + (d/2) log β + ½ L(α) − (d/2) log 2π`` with ``Q(α) ≤ 0`` the data
term (at the optimum ``Q = R(u) − R(u*(α)) ≈ −½ (u − u*)ᵀ(−H)(u − u*)``) and d the number of
scored action entries: a Gaussian in u with precision ``β(−H)``. Under the model, given (α, β),
``T = −2 β Q(α)`` is therefore χ²(d)-distributed, and the posterior predictive PIT of the
recorded actions is

.. math:: p = E_{α, β \mid u}\, F_{χ^2(d)}(−2 β Q(α)).

With a rationality prior Gamma(a, b), ``β | α, u ~ Gamma(a + d/2, b − Q(α))`` and the β
expectation is closed form, ``E_β F_{χ²(d)}(2βq) = I_x(d/2, a + d/2)`` with ``q = −Q(α)``,
``x = q / (b + 2q)`` (I the regularised incomplete beta; :func:`pit_values` uses it, no β
noise). Because β is the scale of the very statistic T (T/β is its sufficient statistic), a
per-window β absorbs a scale misfit: as ``q → ∞``, ``p → I_{1/2}(d/2, a + d/2) < 1`` (0.875 for
d = 2, a = 2), so a window can never be flagged high under the posterior β. The *mixed*
predictive PIT (Gelman, Meng & Stern 1996) redraws the replicate's β from its prior instead,
``p_mixed = E_{α | u} I_{q/(b+q)}(d/2, a)``: under the model (α, β from the prior) and with α
known it is exactly uniform, and it tends to 1 when the actions are noisier than the prior on
β allows. Without a rationality prior (β = 1) both are ``E_{α|u} F_{χ²(d)}(−2Q(α))``.

A window is flagged (``misfit``) when its PIT lies outside [:data:`PIT_LOW`, :data:`PIT_HIGH`]
(two-sided 2 %: too far from the optimum, or too close to it). A track scored first-action by
first-action (one window per new action, independent given α) has the statistic
``Σ_k −2βQ_k ~ χ²(Σ_k d_k)``: the same formulas on the track's composite parts. With
overlapping whole-window scoring the windows share actions, the sum is not χ², and only the
per-window PITs apply.

Serial dependence along a track
-------------------------------
First-action scoring counts each step's new action as a fresh draw given the state: under the
model the whitened residuals ``z_t`` of the recorded first actions
(:meth:`~svo_infer.model.likelihood.LaplaceLikelihood.first_action_residuals`, at the row's
posterior mean of α) are independent from step to step (a martingale difference: the next
action is drawn afresh given the next state), and the track's likelihood is their product. A
driver who executes a plan for several steps, or whose actions are smoothed by the recording
(speeds from differenced positions), has residuals correlated in time, and the product
overstates the information in the track. :func:`serial_correlation` measures it per track: the
lag-1 autocorrelation ``r`` of the residuals, each axis centred on its track mean (a constant
offset, e.g. a misread desired speed, is the PIT's business), pairs only between windows one
stride apart, axes pooled; under independence ``r ≈ N(−1/n, (n − 2)²/(n²(n − 1)k))`` (n steps, k
axes: Moran's moments of the serial correlation coefficient; tests/infer/test_checks.py checks the
level on independent series). A track is flagged
(``misfit_serial``) when the two-sided p-value is below :data:`SERIAL_LEVEL`. Where it is
flagged the track's posterior is too narrow; :func:`serial_temper` gives the AR(1) effective
sample-size factor ``λ = (1 − r) / (1 + r)`` (the variance of a sum of AR(1) terms is
``(1 + r)/(1 − r)`` times the sum of their variances), the power with which
``track(serial="adjust")`` tempers the track's likelihood — a magnitude adjustment of a
composite likelihood (Varin, Reid & Firth 2011; Ribatet, Cooley & Davison 2012) under an AR(1)
approximation, not a model of the dependence.

Sign not identified
-------------------
``R_α = R_0 + cos α R_i + sin α R_g``: where R_g carries no information on a window (no
follower whose braking the ego's plan could change), the likelihood depends on cos α only and
is symmetric under α → −α; the data then say |α|, not its sign. :func:`sign_unidentified` flags
windows with ``max_{α ∈ [0, π/2] ∩ support} |log L(α) − log L(−α)| <`` :data:`SIGN_TOL` nats
(on the likelihood's interpolant, :data:`SIGN_POINTS` points).
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = [
    "PIT_LOW",
    "PIT_HIGH",
    "SIGN_TOL",
    "SIGN_POINTS",
    "chi2_cdf",
    "pit_values",
    "misfit",
    "sign_unidentified",
    "folded_summary",
    "combined_pit",
    "window_checks",
    "ppc_line",
    "SERIAL_LEVEL",
    "serial_correlation",
    "serial_temper",
    "serial_line",
]

PIT_LOW, PIT_HIGH = 0.01, 0.99  # a window whose PIT lies outside [PIT_LOW, PIT_HIGH] is flagged
SIGN_TOL = 0.01  # [nats] max |log L(α) − log L(−α)| below which the sign of α is not identified
SIGN_POINTS = 65  # evaluation points on [0, min(π/2, high, −low)]
SERIAL_LEVEL = 0.01  # a track whose residuals' lag-1 autocorrelation has a two-sided p below this is flagged
SERIAL_MIN_PAIRS = 10  # fewer lag-1 pairs than this: no serial check (NaN)
TEMPER_MIN = 0.05  # the smallest power serial_temper gives (r ≥ 0.905)
_F64 = torch.float64


def chi2_cdf(t, dof) -> torch.Tensor:
    """F_χ²(dof)(t) (broadcasting, float64); NaN where dof ≤ 0 (nothing scored).

    Where every dof is 1 or 2 (a first action: one axis or two) the closed forms
    ``erf(√(t/2))`` and ``1 − e^{−t/2}`` (13× faster than the regularised incomplete gamma on one
    thread, equal to scipy's ``chi2.cdf`` to 5e-15); otherwise ``gammainc(dof/2, t/2)``."""
    t = torch.as_tensor(t, dtype=_F64)
    dof = torch.as_tensor(dof, dtype=_F64)
    t, dof = torch.broadcast_tensors(t, dof)
    x = 0.5 * t.clamp(min=0.0)
    one = dof == 1
    if bool((one | (dof == 2) | (dof <= 0)).all()):
        out = torch.where(one, torch.erf(torch.sqrt(x)), -torch.expm1(-x))
    else:
        out = torch.special.gammainc((0.5 * dof).clamp(min=1e-300), x)
    return torch.where(dof > 0, out, torch.full_like(out, math.nan))


def _betainc(a, b, x) -> torch.Tensor:
    from scipy.special import betainc

    return torch.as_tensor(betainc(np.asarray(a, np.float64), np.asarray(b, np.float64),
                                   np.asarray(x, np.float64)), dtype=_F64)


def pit_values(parts, alpha, beta=None, rationality=None, mixed: bool = False) -> np.ndarray:
    """Posterior predictive PIT per window, ``E_post F_χ²(d)(−2 β Q(α))``.

    Parameters
    ----------
    parts : :class:`~svo_infer.model.likelihood.LikelihoodParts` of N windows (or composite rows).
    alpha : (S, N) posterior draws of α [rad] (or (..., N), flattened).
    beta : optional (S, N) posterior draws of β paired with ``alpha`` (used when no
        ``rationality`` is given); None and no ``rationality``: β = 1.
    rationality : :class:`~svo_infer.model.likelihood.RationalityPrior` or None: the β
        expectation in closed form, given α (module docstring).
    mixed : with ``rationality``, the mixed predictive PIT (β of the replicate from its prior).

    Returns
    -------
    (N,) ndarray in [0, 1]; NaN for windows with nothing scored (d = 0, e.g. censored).
    """
    q, dof = _data_statistic(parts, alpha)
    return _pit(q, dof, beta, rationality, mixed)


def _data_statistic(parts, alpha):
    """``q = −Q(α) ≥ 0`` (S, N) at the draws ``alpha`` (reshaped to (S, N)) and ``dof`` (N,)."""
    N = len(parts)
    a = torch.as_tensor(np.asarray(alpha, np.float64)).reshape(-1, N)
    dof = torch.as_tensor(parts.dof, dtype=_F64).expand(N)
    with torch.no_grad():
        q = -parts.terms(a, masked=False)[0].clamp(max=0.0)  # Q' with integrated nuisance
    return q, dof


def _pit(q, dof, beta=None, rationality=None, mixed=False) -> np.ndarray:
    """:func:`pit_values` given ``q`` (S, N) and ``dof`` (N,)."""
    N = q.shape[-1]
    if rationality is not None:
        sh, rt = float(rationality.shape), float(rationality.rate)
        d2 = (0.5 * dof).expand_as(q)
        if mixed:
            f = _betainc(d2, torch.full_like(q, sh), q / (rt + q))
        else:
            f = _betainc(d2, d2 + sh, q / (rt + 2.0 * q))
    else:
        b = 1.0 if beta is None else torch.as_tensor(np.asarray(beta, np.float64)).reshape(-1, N)
        f = chi2_cdf(2.0 * b * q, dof)
    p = f.mean(0)
    return torch.where(dof > 0, p, torch.full_like(p, math.nan)).numpy()


def misfit(pit) -> np.ndarray:
    """(N,) bool: PIT outside [PIT_LOW, PIT_HIGH] (NaN PITs are not flagged)."""
    p = np.asarray(pit, np.float64)
    with np.errstate(invalid="ignore"):
        return (p < PIT_LOW) | (p > PIT_HIGH)


def sign_unidentified(lik, tol: float = SIGN_TOL, points: int = SIGN_POINTS) -> np.ndarray:
    """(N,) bool: the likelihood is symmetric under α → −α to ``tol`` nats on
    [0, min(π/2, high, −low)] ∩ support (its interpolant; both sides outside the support count
    as equal, one side only as asymmetric). False where the support holds no such pair."""
    interp = lik.interpolant()
    N = len(interp)
    top = min(math.pi / 2, float(lik.high), -float(lik.low))
    if top <= 0 or N == 0:
        return np.zeros(N, dtype=bool)
    a = torch.linspace(0.0, top, int(points), dtype=_F64)[:, None].expand(-1, N)
    with torch.no_grad():
        lp, lm = interp(a, with_grad=False), interp(-a, with_grad=False)
    both_out = torch.isinf(lp) & torch.isinf(lm)
    diff = torch.where(both_out, torch.zeros_like(lp), (lp - lm).abs())
    diff = torch.nan_to_num(diff, nan=math.inf)
    return (diff.max(0).values < tol).numpy()


def folded_summary(draws, hdi_prob: float = 0.9) -> dict:
    """|α| summaries from draws (..., N) [rad]: ``abs_mean``, ``abs_hdi_low``, ``abs_hdi_high`` (N,)."""
    from svo_infer.infer.posterior import _hdi

    d = np.abs(np.asarray(draws, np.float64))
    flat = d.reshape(-1, d.shape[-1])
    h = _hdi(flat, hdi_prob)
    return {"abs_mean": flat.mean(0), "abs_hdi_low": h[:, 0], "abs_hdi_high": h[:, 1]}


def window_checks(lik, alpha, beta=None) -> dict:
    """The per-window check columns for ``estimate``'s extra: ``pit``, ``misfit`` and, with a
    rationality prior, ``pit_mixed``, ``misfit_mixed``; ``sign_unidentified`` (N,) arrays."""
    rat = getattr(lik, "rationality", None)
    q, dof = _data_statistic(lik.parts(), alpha)  # evaluated once for both PITs
    pit = _pit(q, dof, beta, rat)
    out = {"pit": pit, "misfit": misfit(pit)}
    if rat is not None:
        pm = _pit(q, dof, rationality=rat, mixed=True)
        out.update(pit_mixed=pm, misfit_mixed=misfit(pm))
    out["sign_unidentified"] = sign_unidentified(lik)
    return out


def ppc_line(pit, label: str = "pit") -> str:
    """``posterior predictive: k of n windows flagged (PIT outside [0.01, 0.99])``."""
    p = np.asarray(pit, np.float64)
    ok = np.isfinite(p)
    k = int(misfit(p[ok]).sum())
    name = "" if label == "pit" else f" ({label})"
    return (f"posterior predictive{name}: {k} of {int(ok.sum())} windows flagged "
            f"(PIT outside [{PIT_LOW:g}, {PIT_HIGH:g}])")


def combined_pit(parts, alpha, groups, beta=None) -> np.ndarray:
    """PIT of a group's summed statistic ``Σ_k −2 β_k Q_k(α_k) ~ χ²(Σ_k d_k)`` (windows that are
    independent given their parameters: one window per new action along a track, first-action
    scoring, or separate windows), ``E_post F_χ²(Σd)(Σ_k −2β_k Q_k)`` over the paired draws.

    parts : LikelihoodParts of N windows; alpha, beta : (S, N) draws (beta None: β = 1);
    groups : list of index arrays. Returns (len(groups),) ndarray.
    """
    q, dof = _data_statistic(parts, alpha)
    b = 1.0 if beta is None else torch.as_tensor(np.asarray(beta, np.float64)).reshape(-1, q.shape[-1])
    t = 2.0 * b * q  # (S, N)
    out = np.full(len(groups), math.nan)
    for i, g in enumerate(groups):
        g = torch.as_tensor(np.asarray(g, np.int64))
        d = float(dof[g].sum())
        if d > 0:
            out[i] = float(chi2_cdf(t[:, g].sum(1), d).mean())
    return out


def serial_correlation(z, sequences, frames=None) -> dict:
    """Lag-1 autocorrelation of whitened first-action residuals along each sequence of windows.

    Parameters
    ----------
    z : (N, k) residuals (NaN rows: censored or not scored; left out, with the pairs they touch).
    sequences : list of index arrays into the N windows, each one track in time order.
    frames : optional (N,) start frames; a pair counts only where consecutive windows of a
        sequence are one stride apart (the sequence's smallest positive step), so a track with a
        gap is not read across it.

    Returns
    -------
    dict of (len(sequences),) arrays: ``serial_r1`` (r, the axes pooled, each centred on its
    track mean), ``serial_pairs`` (lag-1 pairs), ``serial_z`` ((r + 1/n) / its sd), ``serial_p``
    (two-sided), ``misfit_serial`` (p < :data:`SERIAL_LEVEL`); NaN (and not flagged) with fewer
    than :data:`SERIAL_MIN_PAIRS` pairs.
    """
    from scipy.special import ndtr

    z = np.asarray(z, np.float64)
    z = z[:, None] if z.ndim == 1 else z
    f = None if frames is None else np.asarray(frames, np.int64)
    m = len(sequences)
    out = {k: np.full(m, math.nan) for k in ("serial_r1", "serial_z", "serial_p")}
    out["serial_pairs"] = np.zeros(m, np.int64)
    for i, seq in enumerate(sequences):
        seq = np.asarray(seq, np.int64)
        ok = np.isfinite(z[seq]).all(1)
        adj = ok[1:] & ok[:-1]
        if f is not None and len(seq) > 1:
            step = np.diff(f[seq])
            pos = step[step > 0]
            if len(pos):
                adj &= step == pos.min()
        npair = int(adj.sum())
        out["serial_pairs"][i] = npair
        if npair < SERIAL_MIN_PAIRS:
            continue
        zz = z[seq][ok]
        c = np.zeros_like(z[seq])
        c[ok] = zz - zz.mean(0)
        num = (c[1:][adj] * c[:-1][adj]).sum()
        den = (c[ok] ** 2).sum()
        if den <= 0:
            continue
        r = num / den
        k, n = z.shape[1], int(ok.sum())
        # Moran (1948): (n − 2)²/(n²(n − 1)) per axis, scaled by (n − 1)/pairs where rows drop
        var = (n - 2) ** 2 / (n * n * npair * k)
        stat = (r + 1.0 / n) / math.sqrt(var)
        out["serial_r1"][i], out["serial_z"][i] = r, stat
        out["serial_p"][i] = 2.0 * float(ndtr(-abs(stat)))
    with np.errstate(invalid="ignore"):
        out["misfit_serial"] = out["serial_p"] < SERIAL_LEVEL
    return out


def serial_temper(r1) -> np.ndarray:
    """The AR(1) effective sample-size factor ``λ = (1 − r)/(1 + r)`` for lag-1 autocorrelations
    ``r1`` (…,), clipped to [:data:`TEMPER_MIN`, 1] (1 where r ≤ 0 or NaN: no adjustment)."""
    r = np.nan_to_num(np.asarray(r1, np.float64), nan=0.0).clip(0.0, 1.0)
    return ((1.0 - r) / (1.0 + r)).clip(TEMPER_MIN, 1.0)


def serial_line(flags, r1) -> str:
    """``serial dependence: k of n tracks flagged (…)`` for the CLI."""
    f = np.asarray(flags, bool)
    r = np.asarray(r1, np.float64)
    ok = np.isfinite(r)
    med = f"; median r = {np.median(r[ok]):.2f}" if ok.any() else ""
    return (f"serial dependence (lag-1 autocorrelation of the first-action residuals): {int(f[ok].sum())} of "
            f"{int(ok.sum())} tracks flagged (p < {SERIAL_LEVEL:g}{med}); where flagged the bands are too narrow "
            f"(track(serial='adjust') / --serial adjust tempers them)")
