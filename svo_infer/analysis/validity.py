r"""Does SVO predict who yields in a merge? A predictive-validity report.

:func:`validate_merges` takes a canonical track table, finds its merge events
(:func:`svo_infer.analysis.events.merges`), estimates the SVO of every lag vehicle F and merging
vehicle M, and asks how well F's SVO predicts the outcome (F yielded: ``yielded = True``, or
M merged behind F).

SVO per event (the exact posterior, :class:`~svo_infer.infer.samplers.Grid`):

* ``pre``: F's windows (``length`` frames at 5 Hz, ``stride``) that end after the interaction
  start ``t_start`` and at or before the crossing ``t_cross`` (when none ends after
  ``t_start``: the last one ending before ``t_cross``). Everything F did before the order was
  settled, but including F's reaction to M's approach.
* ``early``: F's windows that end within ``early_s`` (2 s) of the first window end at or after
  ``t_start`` (and before ``t_cross``): the start of the interaction, where the order is still
  open, so the estimate cannot contain the yielding manoeuvre itself.

**Pooling.** A set's SVO is the posterior mean of the *pooled* posterior: the exact product of
its windows' likelihoods with the prior (``track(..., update="exact")``'s last row), each
window's likelihood raised to its share of new actions (``overlap="share"``), so that
overlapping stride-1 windows count every action once
(:func:`svo_infer.temporal.sequential.overlap_weights`). It is the posterior of one constant α given
all of the set's actions; the mean of per-window posterior means (also reported,
``alpha_pre_wmean``) weighs every window's prior-dominated estimate equally and is not a
posterior of anything. The pooled posterior is computed as in
:func:`~svo_infer.temporal.sequential.track_windows` (``update="exact"``), keeping only each set's last
prefix: ``estimate(windows, likelihood=lik.scaled(w).composite(sets).subset(last),
sampler=Grid())``.

Metrics (on the events with an outcome and an estimate):

* ``auc_svo``: the AUC of F's SVO alone (the probability that a yielding F has the larger
  posterior mean than a non-yielding one; ties count ½; no model fitted), a stratified
  bootstrap 95 % interval (``n_boot``) and the two-sided Mann–Whitney p-value;
* the kinematic baseline: logistic regression of ``yielded`` on ``dx_start`` [m] and
  ``dv_start`` [m/s] (M minus F at ``t_start``); with SVO: the same plus α [rad]. Both are
  fitted by Newton's method with a ridge penalty ``ridge`` (on standardised features, not on
  the intercept) and scored out of sample by stratified ``k_folds``-fold cross-validation,
  repeated ``repeats`` times with reshuffled folds: ``auc_base`` / ``auc_full`` are the AUCs of
  the out-of-fold probabilities (averaged over repeats), ``logloss_null`` / ``logloss_base``
  / ``logloss_full`` the mean held-out log-loss [nats per event] (null: the training folds'
  yield rate), and ``gain`` = ``logloss_base − logloss_full`` with its standard error over
  events (positive: SVO adds predictive information to the kinematics).

Merging vs non-merging vehicles: the pooled SVO of every merging vehicle M over its windows
ending at or before its (first) crossing, against that of every vehicle without a lane change
over all its windows (stride ``compare_stride``), with means, medians and a two-sided
Mann–Whitney test.

Reading it. An SVO estimate is read off the driver's behaviour, and behaviour settles the
order: a lag driver who happens to drop back beside M lets M in and looks prosocial. So the AUC
of SVO alone, and even its gain over the kinematic baseline, measure how much the estimated SVO
tells about the outcome, not that a stable trait causes it. On the simulator
(:mod:`svo_infer.sim.merges`, seed 0, 40 merges per file): yielding driven by α — AUC 0.83 /
0.84 (pre / early), gain +0.28 / +0.31 nats per event; the outcome a coin flip — AUC 0.51 /
0.50, gain −0.03; lag drivers blind to M until its lane change, so that the outcome depends on
their noise but not on α — AUC 0.81 / 0.70, gain +0.08 / +0.05. The ``early`` windows leak less
of the manoeuvre than ``pre``; neither removes it.

No scikit-learn: AUC, ROC, the logistic regression and the folds are numpy/scipy.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.analysis.events import bare_table, merges


def _expit(z):
    """The logistic function, overflow-free (0.5 (1 + tanh(z/2)))."""
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(z)))

__all__ = [
    "ValidityReport",
    "validate_merges",
    "auc",
    "roc_curve",
    "fit_logistic",
    "predict_logistic",
    "cross_validate",
]

_EPS_T = 1e-6  # [s] tolerance on window end times


# ---------------------------------------------------------------------------- statistics
def auc(score, label) -> float:
    """Area under the ROC curve of ``score`` for the binary ``label`` (Mann–Whitney form,
    ties count ½); NaN unless both classes are present."""
    s = np.asarray(score, np.float64)
    y = np.asarray(label, bool)
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return math.nan
    from scipy import stats  # lazy: scipy.stats costs ~0.6 s at import

    r = stats.rankdata(s)
    return float((r[y].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))


def roc_curve(score, label):
    """ROC curve: ``(fpr, tpr)`` arrays from (0, 0) to (1, 1), one step per distinct score
    (descending thresholds)."""
    s = np.asarray(score, np.float64)
    y = np.asarray(label, bool)
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s) != 0), len(s) - 1]
    tp = np.cumsum(y)[last]
    fp = np.cumsum(~y)[last]
    P, N = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    return np.r_[0.0, fp / N], np.r_[0.0, tp / P]


def fit_logistic(X, y, ridge: float = 1.0, max_iter: int = 100):
    """Ridge-penalised logistic regression by Newton's method.

    Parameters
    ----------
    X : (n, p) features (standardised inside: mean 0, sd 1 on these rows).
    y : (n,) 0/1 labels.
    ridge : L2 penalty on the standardised coefficients (not the intercept).

    Returns
    -------
    dict with ``coef`` (p + 1,: intercept first, on the standardised scale), ``mean``, ``sd``
    (of the features) and ``converged``.
    """
    X = np.asarray(X, np.float64).reshape(len(y), -1)
    y = np.asarray(y, np.float64)
    mu = X.mean(0)
    sd = X.std(0)
    sd[~(sd > 1e-12)] = 1.0
    Z = np.c_[np.ones(len(y)), (X - mu) / sd]
    pen = np.r_[0.0, np.full(X.shape[1], float(ridge))]
    w = np.zeros(Z.shape[1])
    ybar = np.clip(y.mean(), 1e-6, 1 - 1e-6)
    w[0] = math.log(ybar / (1 - ybar))
    converged = False
    for _ in range(max_iter):
        p = _expit(Z @ w)
        g = Z.T @ (y - p) - pen * w
        H = (Z * (p * (1 - p))[:, None]).T @ Z + np.diag(pen) + 1e-9 * np.eye(len(w))
        step = np.linalg.solve(H, g)
        w = w + step
        if np.abs(step).max() < 1e-9:
            converged = True
            break
    return {"coef": w, "mean": mu, "sd": sd, "converged": converged}


def predict_logistic(model: dict, X) -> np.ndarray:
    """Probabilities of label 1 under a :func:`fit_logistic` model."""
    X = np.asarray(X, np.float64).reshape(len(X), -1)
    Z = np.c_[np.ones(len(X)), (X - model["mean"]) / model["sd"]]
    return _expit(Z @ model["coef"])


def _log_loss(p, y):
    p = np.clip(p, 1e-12, 1 - 1e-12)
    return -(y * np.log(p) + (1 - y) * np.log1p(-p))


def _folds(y, k, rng):
    """Stratified fold numbers (0..k-1) for labels y."""
    f = np.empty(len(y), np.int64)
    for c in (False, True):
        idx = np.flatnonzero(y == c)
        idx = idx[rng.permutation(len(idx))]
        f[idx] = np.arange(len(idx)) % k
    return f


def cross_validate(
    X_sets: dict, y, *, k_folds: int = 5, repeats: int = 20, ridge: float = 1.0, seed: int = 0
) -> dict:
    """Repeated stratified k-fold cross-validation of logistic models on the same folds.

    Parameters
    ----------
    X_sets : ``{name: (n, p) features}`` (``p = 0`` gives the intercept-only model).
    y : (n,) 0/1 labels.
    k_folds : folds (at most the smaller class's count).
    repeats : reshufflings of the folds.

    Returns
    -------
    dict ``{name: {"prob": (n,) out-of-fold probability averaged over repeats,
    "loss": (n,) held-out log-loss [nats] averaged over repeats}}`` and ``"k"``.
    """
    y = np.asarray(y, bool)
    k = int(min(k_folds, y.sum(), (~y).sum()))
    if k < 2:
        raise ValueError(
            f"cross_validate: need at least 2 events of each outcome (have {int(y.sum())} "
            f"and {int((~y).sum())})"
        )
    rng = np.random.default_rng(seed)
    out = {name: {"prob": np.zeros(len(y)), "loss": np.zeros(len(y))} for name in X_sets}
    for _ in range(int(repeats)):
        fold = _folds(y, k, rng)
        for name, X in X_sets.items():
            X = np.asarray(X, np.float64).reshape(len(y), -1)
            p = np.empty(len(y))
            for j in range(k):
                te = fold == j
                if X.shape[1] == 0:
                    p[te] = np.clip(y[~te].mean(), 1e-6, 1 - 1e-6)
                else:
                    m = fit_logistic(X[~te], y[~te], ridge)
                    p[te] = predict_logistic(m, X[te])
            out[name]["prob"] += p / repeats
            out[name]["loss"] += _log_loss(p, y) / repeats
    out["k"] = k
    return out


def _boot_auc(score, y, n_boot, rng):
    y = np.asarray(y, bool)
    pos, neg = np.flatnonzero(y), np.flatnonzero(~y)
    vals = np.empty(n_boot)
    for b in range(n_boot):
        i = np.r_[rng.choice(pos, len(pos)), rng.choice(neg, len(neg))]
        vals[b] = auc(score[i], y[i])
    return float(np.quantile(vals, 0.025)), float(np.quantile(vals, 0.975))


# ---------------------------------------------------------------------------- the report
@dataclass
class ValidityReport:
    """What :func:`validate_merges` returns.

    Attributes
    ----------
    events : the events of :func:`~svo_infer.analysis.events.merges` with, per SVO set ``s`` in
        (``pre``, ``early``), ``alpha_s``, ``sd_s`` [rad] (pooled posterior mean and sd of F),
        ``n_s`` (windows), plus ``alpha_pre_wmean`` (mean of per-window means) and
        ``alpha_merging`` / ``sd_merging`` (M's pooled SVO before the crossing).
    metrics : ``{"pre": {...}, "early": {...}}`` (module docstring): counts ``n, n_yield,
        n_merge_behind``, ``auc_svo, auc_svo_low, auc_svo_high, p_mannwhitney``, ``auc_base,
        auc_full, logloss_null, logloss_base, logloss_full, gain, gain_se, k_folds``,
        ``coef_alpha`` (the full model's α coefficient fitted to all events, per rad);
        ``reason`` where a metric could not be computed.
    vehicles : one row per vehicle compared: ``recording, vehicle_id, group`` (``merging`` /
        ``non_merging``), ``alpha, sd`` [rad], ``n_windows``.
    comparison : ``n_merging, n_non_merging, mean_*, median_*`` [rad], ``u, p_mannwhitney``.
    counts : events found, by outcome, and why events were left out.
    settings : the parameters used.
    """

    events: pd.DataFrame
    metrics: dict
    vehicles: pd.DataFrame
    comparison: dict
    counts: dict
    settings: dict = field(default_factory=dict)
    _roc: dict = field(default_factory=dict, repr=False)

    def text(self) -> str:
        """The plain-text report ``svo-infer validate`` prints."""
        c = self.counts
        L = [
            f"merge events: {c['events']} ({c['on_ramp']} on-ramp, {c['lane_change']} lane change); "
            f"with a lag vehicle within {self.settings.get('distance', 40.0):g} m: {c['with_lag']} "
            f"(F yielded {c['yield']}, M merged behind F {c['merge_behind']}); no partner: {c['none']}",
        ]
        for why, n in c.get("left_out", {}).items():
            if n:
                L.append(f"  left out: {n} event(s): {why}")
        L.append("SVO of the lag vehicle F -> outcome (yielded)  [AUC: 0.5 = no information]")
        names = {
            "pre": "windows ending before the crossing",
            "early": "windows at the interaction start",
        }
        for key in ("pre", "early"):
            m = self.metrics.get(key, {})
            L.append(
                f"  {key:<5} ({names[key]}): n = {m.get('n', 0)} ({m.get('n_yield', 0)} yield, "
                f"{m.get('n_merge_behind', 0)} merge behind)"
            )
            if m.get("reason"):
                L.append(f"        {m['reason']}")
                continue
            L.append(
                f"        AUC SVO alone          {m['auc_svo']:.3f}  (95 % bootstrap {m['auc_svo_low']:.3f}–"
                f"{m['auc_svo_high']:.3f}; Mann–Whitney p = {m['p_mannwhitney']:.3g})"
            )
            L.append(
                f"        AUC kinematic baseline {m['auc_base']:.3f}  (logistic on dx_start, dv_start; "
                f"{m['k_folds']}-fold CV × {self.settings.get('repeats', 20)})"
            )
            L.append(f"        AUC baseline + SVO     {m['auc_full']:.3f}")
            L.append(
                f"        held-out log-loss [nats/event]: null {m['logloss_null']:.3f}, baseline "
                f"{m['logloss_base']:.3f}, baseline + SVO {m['logloss_full']:.3f}; gain of SVO "
                f"{m['gain']:+.3f} ± {m['gain_se']:.3f}"
            )
        cm = self.comparison
        if cm.get("n_merging", 0) and cm.get("n_non_merging", 0):
            L.append(
                f"merging vs non-merging vehicles: mean SVO {cm['mean_merging']:.3f} vs "
                f"{cm['mean_non_merging']:.3f} rad (median {cm['median_merging']:.3f} vs "
                f"{cm['median_non_merging']:.3f}; n = {cm['n_merging']} vs {cm['n_non_merging']}); "
                f"Mann–Whitney U = {cm['u']:.0f}, p = {cm['p_mannwhitney']:.3g}"
            )
        elif self.settings.get("compare", True):
            L.append("merging vs non-merging vehicles: too few vehicles in one of the groups")
        return "\n".join(L)

    def to_dict(self) -> dict:
        """Metrics, comparison, counts and settings (JSON-serialisable)."""

        def clean(v):
            if isinstance(v, dict):
                return {str(k): clean(x) for k, x in v.items()}
            if isinstance(v, (np.floating, float)):
                return None if not np.isfinite(v) else float(v)
            if isinstance(v, (np.integer,)):
                return int(v)
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v

        return clean(
            {
                "metrics": self.metrics,
                "comparison": self.comparison,
                "counts": self.counts,
                "settings": self.settings,
            }
        )

    def save(self, directory) -> dict:
        """Write ``events.csv``, ``vehicles.csv``, ``validity.json`` and ``validity.png`` into
        ``directory``; returns their paths."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        paths = {
            "events": d / "events.csv",
            "vehicles": d / "vehicles.csv",
            "report": d / "validity.json",
            "figure": d / "validity.png",
        }
        self.events.to_csv(paths["events"], index=False)
        self.vehicles.to_csv(paths["vehicles"], index=False)
        paths["report"].write_text(json.dumps(self.to_dict(), indent=2))
        self.plot(paths["figure"])
        return paths

    def plot(self, path=None):
        """The figure: F's SVO by outcome (pre and early), the ROC curves, and the SVO of
        merging vs non-merging vehicles. Returns a :class:`matplotlib.figure.Figure` (a PNG at
        ``path`` when given)."""
        from matplotlib.figure import Figure

        from svo_infer.analysis.plots import DPI

        fig = Figure(figsize=(13, 4), layout="constrained")
        ax1, ax2, ax3 = fig.subplots(1, 3)
        ev = self.events
        rng = np.random.default_rng(0)
        for j, key in enumerate(("pre", "early")):
            col = f"alpha_{key}"
            if col not in ev.columns:
                continue
            known = ev["yielded"].notna()
            yielded = ev["yielded"].fillna(False).astype(bool)
            for k, (mask, colour) in enumerate(
                ((known & yielded, "tab:green"), (known & ~yielded, "tab:red"))
            ):
                v = ev.loc[mask, col].dropna().to_numpy()
                xpos = 2 * j + k
                if len(v):
                    ax1.boxplot([v], positions=[xpos], widths=0.6, showfliers=False)
                    ax1.scatter(
                        xpos + 0.12 * rng.standard_normal(len(v)),
                        v,
                        s=12,
                        color=colour,
                        alpha=0.7,
                        zorder=3,
                    )
        ax1.set_xticks(
            range(4), ["pre\nyield", "pre\nmerge behind", "early\nyield", "early\nmerge behind"]
        )
        ax1.set_ylabel("lag vehicle's SVO α [rad] (pooled posterior mean)")
        ax1.axhline(0.0, color="0.7", lw=0.8)
        ax1.axhline(math.pi / 4, color="0.7", lw=0.8, ls="--")
        ax1.set_title("SVO of yielding vs non-yielding lag vehicles")
        for name, (fpr, tpr, a) in self._roc.items():
            ax2.step(fpr, tpr, where="post", label=f"{name} (AUC {a:.2f})")
        ax2.plot([0, 1], [0, 1], color="0.6", lw=0.8, ls=":")
        ax2.set_xlabel("false positive rate")
        ax2.set_ylabel("true positive rate (yielded)")
        ax2.set_title("ROC: predicting that F yields")
        ax2.legend(fontsize=7, loc="lower right")
        veh = self.vehicles
        if len(veh):
            bins = np.linspace(-math.pi / 2, math.pi, 28)
            for grp, colour in (("merging", "tab:blue"), ("non_merging", "tab:orange")):
                v = veh.loc[veh["group"] == grp, "alpha"].dropna()
                if len(v):
                    ax3.hist(
                        v,
                        bins=bins,
                        alpha=0.55,
                        color=colour,
                        density=True,
                        label=f"{grp.replace('_', '-')} (n={len(v)}, mean {v.mean():.2f})",
                    )
            ax3.legend(fontsize=7)
        ax3.set_xlabel("SVO α [rad] (pooled posterior mean)")
        ax3.set_ylabel("density")
        ax3.set_title("merging vs non-merging vehicles")
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(path, dpi=DPI)
        return fig


def _runs_ok(t5: pd.DataFrame, keys, length: int):
    """The (recording, vehicle) keys with at least ``length`` consecutive 5 Hz frames."""
    step = int(t5.attrs.get("frame_step", 1)) or 1
    out = set()
    for (rec, vid), g in t5.groupby(["recording", "vehicle_id"], sort=False):
        if (str(rec), int(vid)) not in keys:
            continue
        f = g["frame"].to_numpy()
        brk = np.flatnonzero(np.diff(f) != step)
        lens = np.diff(np.r_[0, brk + 1, len(f)])
        if len(lens) and lens.max() >= length:
            out.add((str(rec), int(vid)))
    return out


def _pooled(wins, lik, sets, prior, seed):
    """Pooled exact posterior (mean, sd) of each set of window rows (module docstring)."""
    from svo_infer.infer.estimate import estimate
    from svo_infer.infer.samplers import Grid
    from svo_infer.temporal.sequential import overlap_weights

    sets = [np.asarray(s, np.int64) for s in sets]
    n = len(sets)
    mean = np.full(n, np.nan)
    sd = np.full(n, np.nan)
    live = [i for i, s in enumerate(sets) if len(s)]
    if not live:
        return mean, sd
    flat = np.concatenate([sets[i] for i in live])
    sub = wins[flat]
    # each set as its own sequence: consecutive positions in the concatenation
    bounds = np.cumsum([0] + [len(sets[i]) for i in live])
    seqs = [np.arange(bounds[j], bounds[j + 1]) for j in range(len(live))]
    scored = lik.subset(flat)
    if getattr(lik, "scoring", "window") != "first-action":  # as track_windows: each action once
        scored = scored.scaled(overlap_weights(sub, seqs, "share"))
    comp = scored.composite(seqs, 1.0)
    last = bounds[1:] - 1
    post = estimate(
        sub[last],
        prior=prior,
        likelihood=comp.subset(last),
        sampler=Grid(num_chains=2, num_samples=50),
        seed=seed,
        progress=False,
        warn=False,
    )
    mean[live] = post.mean
    sd[live] = post.sd
    return mean, sd


def _select(t_end, a, b):
    """Rows with a < t_end <= b [s]."""
    return np.flatnonzero((t_end > a + _EPS_T) & (t_end <= b + _EPS_T))


def validate_merges(
    tracks,
    events=None,
    *,
    prior=None,
    reward=None,
    likelihood=None,
    length: int = 15,
    stride: int = 1,
    early_s: float = 2.0,
    desired_speed=None,
    compare: bool = True,
    compare_stride: int = 5,
    k_folds: int = 5,
    repeats: int = 20,
    ridge: float = 1.0,
    n_boot: int = 2000,
    seed: int = 0,
    progress: bool = False,
    **merge_options,
) -> ValidityReport:
    """The predictive-validity report of SVO for merge outcomes (module docstring).

    Parameters
    ----------
    tracks : a canonical track table, or a list of them (e.g. several recordings of one
        location, each read with its own loader call); any rate (windows are built at 5 Hz
        after :func:`svo_infer.resample`). The events of all tables are pooled.
    events : the events (default ``merges(table, **merge_options)`` per table), a DataFrame
        or a list matching ``tracks``.
    prior, reward, likelihood : as :func:`svo_infer.estimate` (``likelihood`` a
        :class:`~svo_infer.LikelihoodSpec`; simulated files want their ``reward.json`` and
        ``actions="longitudinal"``).
    length, stride : window length and stride [frames at 5 Hz] of the SVO windows.
    early_s : [s] span of the ``early`` window ends after the first one at the interaction start.
    desired_speed : passed to :func:`svo_infer.windows`.
    compare : also compare merging with non-merging vehicles (their windows at
        ``compare_stride``).
    k_folds, repeats, ridge : the cross-validation (:func:`cross_validate`).
    n_boot : bootstrap resamples of the AUC interval.
    seed : seeds the folds, the bootstrap and the posterior draws.
    progress : print what is being done.
    merge_options : ``distance, ref_s, min_dwell_s, min_lateral_m, ramp_m`` of
        :func:`~svo_infer.analysis.events.merges`.

    Returns
    -------
    ValidityReport
    """
    from svo_infer.model.likelihood import as_spec
    from svo_infer.model.priors import as_prior

    tables = list(tracks) if isinstance(tracks, (list, tuple)) else [tracks]
    if not tables:
        raise ValueError("validate_merges: no track table given")
    if events is None:
        evs = [None] * len(tables)
    elif isinstance(events, (list, tuple)):
        evs = list(events)
    else:
        evs = [events]
    if len(evs) != len(tables):
        raise ValueError(
            f"validate_merges: {len(evs)} event table(s) for {len(tables)} track table(s)"
        )
    p0 = as_prior(prior, scalar=True, where="validate_merges")
    spec = as_spec(likelihood, reward, where="validate_merges")
    opts = dict(
        length=int(length),
        stride=int(stride),
        early_s=float(early_s),
        desired_speed=desired_speed,
        compare=bool(compare),
        compare_stride=int(compare_stride),
        seed=int(seed),
        progress=progress,
    )
    parts = [
        _estimate_table(t, e, spec, p0, opts, merge_options)
        for t, e in zip(tables, evs, strict=True)
    ]
    events = pd.concat([p[0] for p in parts], ignore_index=True)
    vehicles = pd.concat([p[1] for p in parts], ignore_index=True)
    counts: dict = {}
    for _, _, c in parts:
        for k, v in c.items():
            if isinstance(v, dict):
                d = counts.setdefault(k, {})
                for kk, vv in v.items():
                    d[kk] = d.get(kk, 0) + vv
            else:
                counts[k] = counts.get(k, 0) + v
    metrics, roc = {}, {}
    for key in ("pre", "early"):
        metrics[key], curves = _metrics(
            events, f"alpha_{key}", k_folds, repeats, ridge, n_boot, seed
        )
        for name, curve in curves.items():
            if name == "baseline":  # the kinematic baseline: drawn once (from the pre events)
                roc.setdefault("kinematic baseline (CV)", curve)
            else:
                roc[f"{name} ({key})"] = curve
    settings = {
        **{k: v for k, v in opts.items() if k not in ("progress", "desired_speed")},
        "desired_speed": desired_speed
        if isinstance(desired_speed, (str, float, int, type(None)))
        else "given",
        "k_folds": int(k_folds),
        "repeats": int(repeats),
        "ridge": float(ridge),
        "n_boot": int(n_boot),
        "distance": float(merge_options.get("distance", 40.0)),
        "merge_options": {k: float(v) for k, v in merge_options.items()},
        "prior": {
            "loc": float(p0.loc),
            "scale": float(p0.scale),
            "low": float(p0.low),
            "high": float(p0.high),
        },
        "likelihood": {"laplace": spec.laplace, "actions": spec.actions},
        "pooling": "exact posterior of each window set (overlap='share'); its mean",
        "files": [str(t.attrs.get("source", "")) for t in tables],
    }
    return ValidityReport(
        events=events,
        metrics=metrics,
        vehicles=vehicles,
        comparison=_comparison(vehicles),
        counts=counts,
        settings=settings,
        _roc=roc,
    )


def _estimate_table(tracks, events, spec, p0, opts, merge_options):
    """Events of one table with the SVO columns, the compared vehicles, and counts."""
    from svo_infer.data import resample
    from svo_infer.data import windows as make_windows
    from svo_infer.infer.estimate import estimate
    from svo_infer.infer.samplers import Grid

    length, stride, seed = opts["length"], opts["stride"], opts["seed"]
    low, high = float(p0.low), float(p0.high)
    if events is None:
        events = merges(tracks, **merge_options)
    events = events.copy()
    fr = float(tracks.attrs.get("frame_rate", 5.0))
    bare = bare_table(tracks)  # pandas copies attrs on every operation: keep only the small ones
    t5 = bare if abs(fr - 5.0) < 1e-9 else resample(bare, hz=5)
    counts = {
        "events": int(len(events)),
        "on_ramp": int((events["kind"] == "on_ramp").sum()),
        "lane_change": int((events["kind"] == "lane_change").sum()),
        "with_lag": int((events["lag_id"] > 0).sum()),
        "yield": int((events["outcome"] == "yield").sum()),
        "merge_behind": int((events["outcome"] == "merge_behind").sum()),
        "none": int((events["outcome"] == "none").sum()),
    }
    lagged = (events["lag_id"] > 0).to_numpy()
    lag_keys = [
        (str(r), int(v)) for r, v in zip(events["recording"], events["lag_id"], strict=True)
    ]
    need = {k for k, m in zip(lag_keys, lagged, strict=True) if m}
    need |= {
        (str(r), int(v)) for r, v in zip(events["recording"], events["merging_id"], strict=True)
    }
    ok = _runs_ok(t5, need, length) if need else set()
    for c in (
        "alpha_pre",
        "sd_pre",
        "n_pre",
        "alpha_early",
        "sd_early",
        "n_early",
        "alpha_pre_wmean",
        "alpha_merging",
        "sd_merging",
        "n_merging",
    ):
        events[c] = np.nan
    if opts["progress"]:
        print(
            f"validate: {tracks.attrs.get('source', '')}: {len(events)} event(s); windows of "
            f"{len(ok)} vehicle(s)"
        )
    sets = {"pre": [], "early": [], "merging": []}
    wins = None
    if ok:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            wins = make_windows(
                t5,
                vehicle_id=sorted(ok),
                length=length,
                stride=stride,
                desired_speed=opts["desired_speed"],
            )
        rec = np.asarray(wins.recording).astype(str)
        vid = np.asarray(wins.vehicle_id)
        t_end = np.asarray(wins.t_end, np.float64)
        rows_of = {
            (str(k[0]), int(k[1])): np.asarray(v)
            for k, v in pd.Series(np.arange(len(wins)))
            .groupby([rec, vid])
            .apply(np.asarray)
            .items()
        }
    first_cross = {
        (str(k[0]), int(k[1])): float(v)
        for k, v in events.groupby(["recording", "merging_id"])["t_cross"].min().items()
    }
    empty = np.zeros(0, np.int64)
    for e, lag_key in zip(events.itertuples(index=False), lag_keys, strict=True):
        for key in sets:
            sets[key].append(empty)
        m_key = (str(e.recording), int(e.merging_id))
        if wins is not None and m_key in ok:
            rows = rows_of.get(m_key, empty)
            sets["merging"][-1] = rows[_select(t_end[rows], -np.inf, first_cross[m_key])]
        if e.lag_id <= 0 or lag_key not in ok or wins is None:
            continue
        rows = rows_of.get(lag_key, empty)
        te = t_end[rows]
        pre = rows[_select(te, e.t_start, e.t_cross)]
        if not len(pre):  # none ends inside the interaction: the last one before the crossing
            before = rows[te <= e.t_cross + _EPS_T]
            pre = before[np.argsort(t_end[before])[-1:]]
        sets["pre"][-1] = pre
        inside = te[(te >= e.t_start - _EPS_T) & (te <= e.t_cross + _EPS_T)]
        if len(inside):
            e0 = inside.min()
            sets["early"][-1] = rows[
                _select(te, e0 - 2 * _EPS_T, min(e0 + opts["early_s"], e.t_cross))
            ]
    vehicles = pd.DataFrame(
        columns=["recording", "vehicle_id", "group", "alpha", "sd", "n_windows"]
    )
    if wins is not None:
        used = np.unique(np.concatenate([np.concatenate(v) for v in sets.values()])).astype(
            np.int64
        )
        if len(used):
            if opts["progress"]:
                print(f"validate: likelihood of {len(used)} window(s)")
            pos = np.full(len(wins), -1, np.int64)
            pos[used] = np.arange(len(used))
            wu = wins[used]
            lik = spec.build(wu, low, high)
            lik.interpolant()
            per = estimate(
                wu,
                prior=p0,
                likelihood=lik,
                sampler=Grid(num_chains=2, num_samples=20),
                seed=seed,
                progress=False,
                warn=False,
            ).mean
            for key in sets:
                idx = [pos[x] for x in sets[key]]
                m, sd = _pooled(wu, lik, idx, p0, seed)
                events[f"alpha_{key}"] = m
                events[f"sd_{key}"] = sd
                events[f"n_{key}"] = [len(x) for x in idx]
                if key == "pre":
                    events["alpha_pre_wmean"] = [
                        float(per[x].mean()) if len(x) else np.nan for x in idx
                    ]
    if opts["compare"]:
        vehicles = _compare(
            t5,
            events,
            length,
            opts["compare_stride"],
            opts["desired_speed"],
            spec,
            p0,
            low,
            high,
            seed,
            opts["progress"],
        )
    short = sum(1 for k, m in zip(lag_keys, lagged, strict=True) if m and k not in ok)
    counts["left_out"] = {
        "no lag vehicle within the interaction distance": int((~lagged).sum()),
        "the lag vehicle's track is shorter than one window": int(short),
        "no window of the lag vehicle ends before the crossing": int(
            (lagged & events["alpha_pre"].isna().to_numpy()).sum() - short
        ),
    }
    return events, vehicles, counts


def _metrics(events, col, k_folds, repeats, ridge, n_boot, seed):
    ev = events[
        events["yielded"].notna()
        & events[col].notna()
        & events["dx_start"].notna()
        & events["dv_start"].notna()
    ]
    y = ev["yielded"].astype(bool).to_numpy()
    a = ev[col].to_numpy(np.float64)
    m = {"n": int(len(ev)), "n_yield": int(y.sum()), "n_merge_behind": int((~y).sum())}
    if min(m["n_yield"], m["n_merge_behind"]) < 2:
        m["reason"] = "needs at least 2 events of each outcome"
        return m, {}
    rng = np.random.default_rng(seed)
    m["auc_svo"] = auc(a, y)
    m["auc_svo_low"], m["auc_svo_high"] = _boot_auc(a, y, int(n_boot), rng)
    from scipy import stats

    m["p_mannwhitney"] = float(stats.mannwhitneyu(a[y], a[~y], alternative="two-sided").pvalue)
    Xb = ev[["dx_start", "dv_start"]].to_numpy(np.float64)
    Xf = np.c_[Xb, a]
    cv = cross_validate(
        {"null": np.zeros((len(y), 0)), "baseline": Xb, "full": Xf},
        y,
        k_folds=k_folds,
        repeats=repeats,
        ridge=ridge,
        seed=seed,
    )
    m["k_folds"] = int(cv["k"])
    m["auc_base"] = auc(cv["baseline"]["prob"], y)
    m["auc_full"] = auc(cv["full"]["prob"], y)
    for name in ("null", "baseline", "full"):
        m[f"logloss_{'base' if name == 'baseline' else name}"] = float(cv[name]["loss"].mean())
    d = cv["baseline"]["loss"] - cv["full"]["loss"]
    m["gain"] = float(d.mean())
    m["gain_se"] = float(d.std(ddof=1) / math.sqrt(len(d)))
    full = fit_logistic(Xf, y, ridge)
    m["coef_alpha"] = float(full["coef"][-1] / full["sd"][-1])
    curves = {
        "SVO alone": (*roc_curve(a, y), m["auc_svo"]),
        "baseline": (*roc_curve(cv["baseline"]["prob"], y), m["auc_base"]),
        "baseline + SVO (CV)": (*roc_curve(cv["full"]["prob"], y), m["auc_full"]),
    }
    return m, curves


def _compare(t5, events, length, stride, desired_speed, spec, p0, low, high, seed, progress):
    """Pooled SVO of merging vehicles (before their first crossing) and of vehicles that never
    change lanes (all their windows at ``stride``)."""
    from svo_infer.data import windows as make_windows

    rows = []
    merging = events.dropna(subset=["alpha_merging"]).drop_duplicates(["recording", "merging_id"])
    for _, e in merging.iterrows():
        rows.append(
            (
                str(e["recording"]),
                int(e["merging_id"]),
                "merging",
                float(e["alpha_merging"]),
                float(e["sd_merging"]),
                int(e["n_merging"]),
            )
        )
    if not rows:  # no merging vehicle to compare with
        return pd.DataFrame(
            rows, columns=["recording", "vehicle_id", "group", "alpha", "sd", "n_windows"]
        )
    changed = set()
    for (rec, vid), g in t5.groupby(["recording", "vehicle_id"], sort=False):
        if g["lane_id"].nunique() > 1:
            changed.add((str(rec), int(vid)))
    keys = {
        (str(r), int(v))
        for r, v in t5[["recording", "vehicle_id"]].drop_duplicates().itertuples(index=False)
    }
    keys -= changed
    ok = sorted(_runs_ok(t5, keys, length))
    if ok:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            w = make_windows(
                t5, vehicle_id=ok, length=length, stride=stride, desired_speed=desired_speed
            )
        if progress:
            print(f"validate: {len(ok)} non-merging vehicle(s), {len(w)} window(s)")
        lik = spec.build(w, low, high)
        rec = np.asarray(w.recording).astype(str)
        vid = np.asarray(w.vehicle_id)
        groups = pd.Series(np.arange(len(w))).groupby([rec, vid]).apply(np.asarray)
        m, s = _pooled(w, lik, list(groups.to_numpy()), p0, seed)
        for (r, v), mm, ss, idx in zip(groups.index, m, s, groups.to_numpy(), strict=True):
            rows.append((str(r), int(v), "non_merging", float(mm), float(ss), int(len(idx))))
    return pd.DataFrame(
        rows, columns=["recording", "vehicle_id", "group", "alpha", "sd", "n_windows"]
    )


def _comparison(veh: pd.DataFrame) -> dict:
    a = veh.loc[veh["group"] == "merging", "alpha"].dropna().to_numpy(np.float64)
    b = veh.loc[veh["group"] == "non_merging", "alpha"].dropna().to_numpy(np.float64)
    out = {"n_merging": int(len(a)), "n_non_merging": int(len(b))}
    if len(a) and len(b):
        from scipy import stats

        res = stats.mannwhitneyu(a, b, alternative="two-sided")
        out.update(
            mean_merging=float(a.mean()),
            mean_non_merging=float(b.mean()),
            median_merging=float(np.median(a)),
            median_non_merging=float(np.median(b)),
            u=float(res.statistic),
            p_mannwhitney=float(res.pvalue),
        )
    return out
