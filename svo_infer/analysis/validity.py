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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.analysis.merge_estimates import _estimate_table
from svo_infer.analysis.statistics import (
    auc,
    bootstrap_auc,
    cross_validate,
    fit_logistic,
    roc_curve,
)

__all__ = ["ValidityReport", "validate_merges"]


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
    events : the events (default ``find_merges(table, **merge_options)`` per table), a DataFrame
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
    m["auc_svo_low"], m["auc_svo_high"] = bootstrap_auc(a, y, int(n_boot), rng)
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
