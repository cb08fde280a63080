r"""Does SVO predict who yields in a merge? A predictive-validity report.

:func:`validate_merges` takes canonical track tables (one, or the recordings of a location),
finds their merge events (:func:`svo_infer.analysis.events.find_merges`), estimates the SVO of
every lag vehicle F and merging vehicle M, and asks how well F's SVO predicts the outcome (F
yielded: ``yielded = True``, or M merged behind F). The events of all tables are pooled.

SVO per event (the exact posterior, :class:`~svo_infer.infer.samplers.Grid`, unless another
``sampler`` is given):

* ``pre``: F's windows (``length`` frames at 5 Hz, ``stride``) that end after the interaction
  start ``t_start`` and at or before the crossing ``t_cross`` (when none ends after
  ``t_start``: the last one ending before ``t_cross``). Everything F did before the order was
  settled, but including F's reaction to M's approach.
* ``early``: F's windows that end within ``early_s`` (2 s) of the first window end at or after
  ``t_start`` (and before ``t_cross``): the start of the interaction, where the order is still
  open, so the estimate cannot contain the yielding manoeuvre itself.

**Lag vehicles seen for less than one window.** In recorded data the lag vehicle often enters
the field of view less than ``length`` frames (3 s) before the crossing, so that no window of
it ends before the crossing. Such an F is scored on what there is: the same sets built from
windows of ``min_length`` frames (default 5: four actions per window, a 0.8 s planning
horizon instead of 2.8 s), provided F is seen for at least ``min_length`` consecutive 5 Hz
frames up to the crossing (``frames_before``); the event's ``length_pre`` / ``length_early``
say which windows were used, and the report counts the events on shorter windows by outcome
(``n_short*``). With first-action scoring a set of ``k`` frames gives ``k − min_length + 1``
scored actions.

**Pooling.** A set's SVO is the posterior mean of the *pooled* posterior: the exact product of
its windows' likelihoods with the prior (``track(..., update="exact")``'s last row), each
window's likelihood raised to its share of new actions (``overlap="share"``, window scoring;
first-action scoring counts every action once as it is), so that overlapping stride-1 windows
count every action once (:func:`svo_infer.temporal.sequential.overlap_weights`). It is the
posterior of one constant α given all of the set's actions; the mean of per-window posterior
means (also reported, ``alpha_pre_wmean``) weighs every window's prior-dominated estimate
equally and is not a posterior of anything. ``kl_pre`` / ``kl_early`` is the pooled
posterior's ``kl_data`` [nats] (:func:`svo_infer.infer.grid.information`: KL of the posterior
to the Laplace normaliser's "posterior", what the scored actions add about α).

**Time to the conflict point.** The conflict point is M's position ``x_conflict`` at the
crossing (its centre on the lane boundary). At ``t_start``, ``ttc_lag = (x_conflict − x_F) /
max(vx_F, 0.5 m/s)`` and ``ttc_merging`` likewise for M [s] (constant speeds); ``dt_conflict
= ttc_lag − ttc_merging`` [s] (positive: M would arrive first).

Metrics, per set, on the events *used* (a lag vehicle, a known outcome, an estimate and the
baseline's kinematics; every other event is counted under the first reason of
:data:`LEFT_OUT` that applies, and ``n`` plus the left-out counts is the number of events):

* ``auc_svo``: the AUC of F's SVO alone (the probability that a yielding F has the larger
  posterior mean than a non-yielding one; ties count ½; no model fitted), a stratified
  bootstrap 95 % interval (``n_boot``) and the two-sided Mann–Whitney p-value;
* the kinematic baseline (:data:`BASELINE`): logistic regression of ``yielded`` on the gap
  ``dx_start`` [m], the relative speed ``dv_start`` [m/s] (M minus F at ``t_start``) and
  ``dt_conflict`` [s]; with SVO: the same plus α [rad]. Both are fitted by Newton's method with
  a ridge penalty ``ridge`` (on standardised features, not on the intercept) and scored out of
  sample by stratified ``k_folds``-fold cross-validation, repeated ``repeats`` times with
  reshuffled folds: ``auc_base`` / ``auc_full`` are the AUCs of the out-of-fold probabilities
  (averaged over repeats), with stratified bootstrap intervals of those probabilities (the
  fits are not redone), ``logloss_null`` / ``logloss_base`` / ``logloss_full`` the mean
  held-out log-loss [nats per event] (null: the training folds' yield rate), and ``gain`` =
  ``logloss_base − logloss_full`` (positive: SVO adds predictive information to the
  kinematics) with its standard error and a 95 % interval ``gain_low, gain_high`` from a
  stratified bootstrap **over events** of the per-event held-out gains (each averaged over the
  CV repeats);
* how far the posteriors moved: the share of events whose F has ``kl_data`` above
  :data:`~svo_infer.infer.estimate.WEAK_DATA_KL` (0.1 nats, the threshold of
  :func:`svo_infer.estimate`'s weak-data warning) with its Wilson 95 % interval, the median
  ``kl_data`` and the median posterior sd against the prior's;
* the verdict (``verdict``, ``no_information``): SVO carries no information when the AUC
  interval covers 0.5 and the gain interval does not lie above 0, or when the posteriors
  equal the prior (the share's upper bound is below ½: most lag drivers' data move their
  posterior less than the threshold); the report says so in words, with the numbers.

Merging vs non-merging vehicles: the pooled SVO of every merging vehicle M over its windows
ending at or before its (first) crossing, against that of every vehicle without a lane change
over all its windows (stride ``compare_stride``), with means, medians and a two-sided
Mann–Whitney test.

Reading it. An SVO estimate is read off the driver's behaviour, and behaviour settles the
order: a lag driver who happens to drop back beside M lets M in and looks prosocial. So the AUC
of SVO alone, and even its gain over the kinematic baseline, measure how much the estimated SVO
tells about the outcome, not that a stable trait causes it. The ``early`` windows leak less of
the manoeuvre than ``pre``; neither removes it. Figures on the simulator
(:mod:`svo_infer.sim.merges`) are in tests/analysis/test_validity.py's output.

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
from svo_infer.analysis.merge_metrics import (  # noqa: F401 (re-exported: tests import them)
    BASELINE,
    LEFT_OUT,
    _comparison,
    _information,
    _left_out,
    _metrics,
    _verdict,
)
from svo_infer.analysis.statistics import (  # noqa: F401 (names of the former module)
    auc,
    bootstrap_auc,
    cross_validate,
    fit_logistic,
    roc_curve,
)
from svo_infer.infer.estimate import WEAK_DATA_KL

__all__ = ["ValidityReport", "validate_merges", "BASELINE", "LEFT_OUT"]


# ---------------------------------------------------------------------------- the report
@dataclass
class ValidityReport:
    """What :func:`validate_merges` returns.

    Attributes
    ----------
    events : the events of :func:`~svo_infer.analysis.events.find_merges` with
        ``x_conflict, ttc_lag, ttc_merging, dt_conflict`` (module docstring), ``frames_before``
        (F's consecutive 5 Hz frames up to the crossing), per SVO set ``s`` in (``pre``,
        ``early``) ``alpha_s``, ``sd_s`` [rad] (pooled posterior mean and sd of F), ``kl_s``
        [nats] (its ``kl_data``), ``n_s`` (windows), ``length_s`` (their frames),
        ``left_out_s`` (why the event is not used; ``""``: used), plus ``alpha_pre_wmean``
        (mean of per-window means) and ``alpha_merging`` / ``sd_merging`` (M's pooled SVO
        before the crossing).
    metrics : ``{"pre": {...}, "early": {...}}`` (module docstring): counts ``events, n,
        n_yield, n_merge_behind, n_short, n_short_yield, n_short_merge_behind,
        n_start_censored``, ``left_out``
        (reason -> events), ``auc_svo, auc_svo_low, auc_svo_high, p_mannwhitney``, ``auc_base``
        and ``auc_full`` with ``_low, _high``, ``logloss_null, logloss_base, logloss_full, gain,
        gain_se, gain_low, gain_high, k_folds``, ``coef_alpha`` (the full model's α
        coefficient fitted to all events, per rad), ``n_estimated, n_informative,
        share_informative`` with ``_low, _high``, ``median_kl_data, median_sd, prior_sd,
        posteriors_prior``, ``no_information, verdict``; ``reason`` where the AUC and the
        cross-validation could not be computed.
    vehicles : one row per vehicle compared: ``recording, vehicle_id, group`` (``merging`` /
        ``non_merging``), ``alpha, sd`` [rad], ``n_windows``.
    comparison : ``n_merging, n_non_merging, mean_*, median_*`` [rad], ``u, p_mannwhitney``.
    counts : events found, by outcome, ``recordings``, ``tables``, and for the ``pre`` set
        ``used`` and ``left_out`` (reason -> events; with ``used`` they add up to ``events``).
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
        st = self.settings
        L = [
            f"recordings: {c.get('recordings', 0)} ({c.get('tables', 1)} table(s)); merge events: "
            f"{c['events']} ({c['on_ramp']} on-ramp, {c['lane_change']} lane change); "
            f"with a lag vehicle within {st.get('distance', 40.0):g} m: {c['with_lag']} "
            f"(F yielded {c['yield']}, M merged behind F {c['merge_behind']}); no partner: {c['none']}",
        ]
        L.append("SVO of the lag vehicle F -> outcome (yielded)  [AUC: 0.5 = no information]")
        names = {
            "pre": "windows ending before the crossing",
            "early": "windows at the interaction start",
        }
        base = ", ".join(st.get("baseline", BASELINE))
        for key in ("pre", "early"):
            m = self.metrics.get(key, {})
            L.append(
                f"  {key:<5} ({names[key]}): n = {m.get('n', 0)} of {m.get('events', 0)} events "
                f"({m.get('n_yield', 0)} yield, {m.get('n_merge_behind', 0)} merge behind); "
                f"{m.get('n_short', 0)} of them ({m.get('n_short_yield', 0)} yield, "
                f"{m.get('n_short_merge_behind', 0)} merge behind) on windows of "
                f"{st.get('min_length', 5)} frames (F seen for less than one "
                f"{st.get('length', 15)}-frame window)"
            )
            if m.get("n_start_censored"):
                L.append(
                    f"        {m['n_start_censored']} of them with the interaction start unobserved "
                    "(start_censored): their baseline kinematics are taken when both are first seen, "
                    "possibly just before the crossing"
                )
            for why, n in m.get("left_out", {}).items():
                L.append(f"        left out: {n} event(s): {why}")
            if m.get("reason"):
                L.append(f"        no AUC: {m['reason']}")
            else:
                L.append(
                    f"        AUC SVO alone          {m['auc_svo']:.3f}  (95 % bootstrap "
                    f"{m['auc_svo_low']:.3f}–{m['auc_svo_high']:.3f}; Mann–Whitney p = "
                    f"{m['p_mannwhitney']:.3g})"
                )
                L.append(
                    f"        AUC kinematic baseline {m['auc_base']:.3f}  (95 % {m['auc_base_low']:.3f}–"
                    f"{m['auc_base_high']:.3f}; logistic on {base}; {m['k_folds']}-fold CV × "
                    f"{st.get('repeats', 20)})"
                )
                L.append(
                    f"        AUC baseline + SVO     {m['auc_full']:.3f}  (95 % {m['auc_full_low']:.3f}–"
                    f"{m['auc_full_high']:.3f})"
                )
                L.append(
                    f"        held-out log-loss [nats/event]: null {m['logloss_null']:.3f}, baseline "
                    f"{m['logloss_base']:.3f}, baseline + SVO {m['logloss_full']:.3f}; gain of SVO "
                    f"{m['gain']:+.3f} (95 % {m['gain_low']:+.3f} to {m['gain_high']:+.3f}, "
                    f"bootstrap over events; se {m['gain_se']:.3f})"
                )
            if m.get("verdict"):
                L.append(f"        => {m['verdict']}")
        cm = self.comparison
        if cm.get("n_merging", 0) and cm.get("n_non_merging", 0):
            L.append(
                f"merging vs non-merging vehicles: mean SVO {cm['mean_merging']:.3f} vs "
                f"{cm['mean_non_merging']:.3f} rad (median {cm['median_merging']:.3f} vs "
                f"{cm['median_non_merging']:.3f}; n = {cm['n_merging']} vs {cm['n_non_merging']}); "
                f"Mann–Whitney U = {cm['u']:.0f}, p = {cm['p_mannwhitney']:.3g}"
            )
        elif st.get("compare", True):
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
        ax1.set_xlim(-0.5, 3.5)
        if not ax1.collections:  # no scored lag vehicle
            ax1.text(1.5, 0.5, "no merge event with a scored lag vehicle", ha="center", va="center",
                     fontsize=8, color="0.35", transform=ax1.get_xaxis_transform())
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
        if self._roc:
            ax2.legend(fontsize=7, loc="lower right")
        else:  # fewer than 2 events of each outcome: no curve, say so on the panel
            ax2.text(0.5, 0.5, "no ROC: too few scored events\n(needs ≥ 2 of each outcome)",
                     ha="center", va="center", fontsize=8, color="0.35", transform=ax2.transAxes)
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
        if ax3.get_legend_handles_labels()[0]:
            ax3.legend(fontsize=7)
        else:  # no vehicle with a posterior
            ax3.text(0.5, 0.5, "no vehicle estimated", ha="center", va="center", fontsize=8, color="0.35",
                     transform=ax3.transAxes)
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
    sampler="grid",
    seed: int = 0,
    progress: bool = True,
    length: int = 15,
    min_length: int = 5,
    stride: int = 1,
    early_s: float = 2.0,
    desired_speed=None,
    compare: bool = True,
    compare_stride: int = 5,
    k_folds: int = 5,
    repeats: int = 20,
    ridge: float = 1.0,
    n_boot: int = 2000,
    **merge_options,
) -> ValidityReport:
    """The predictive-validity report of SVO for merge outcomes (module docstring).

    Parameters
    ----------
    tracks : a canonical track table, or a list of them (e.g. the recordings of one location,
        each read with its own loader call); any rate (windows are built at 5 Hz after
        :func:`svo_infer.resample`). The events of all tables (and recordings) are pooled.
    events : the events (default ``find_merges(table, **merge_options)`` per table), a DataFrame
        or a list matching ``tracks``.
    prior, reward, likelihood, sampler, seed, progress : as :func:`svo_infer.estimate`
        (``likelihood`` a :class:`~svo_infer.LikelihoodSpec`; simulated files want their
        ``reward.json`` and ``actions="longitudinal"``). ``sampler``: default the exact grid;
        another sampler is used for every pooled posterior. ``seed`` also seeds the folds and
        the bootstraps; ``progress`` shows a tqdm bar over the tables (messages go to logging).
    length, stride : window length and stride [frames at 5 Hz] of the SVO windows.
    min_length : [frames at 5 Hz] the shortest windows (``min_length − 1`` actions each) used for
        a lag vehicle with no ``length``-frame window in a set (module docstring); it must be
        seen for at least ``min_length`` consecutive frames up to the crossing. ``min_length =
        length``: no shorter windows.
    early_s : [s] span of the ``early`` window ends after the first one at the interaction start.
    desired_speed : passed to :func:`svo_infer.windows`.
    compare : also compare merging with non-merging vehicles (their windows at
        ``compare_stride``).
    k_folds, repeats, ridge : the cross-validation (:func:`cross_validate`).
    n_boot : bootstrap resamples of the intervals.
    merge_options : ``distance, ref_s, min_dwell_s, min_lateral_m, ramp_m`` of
        :func:`~svo_infer.analysis.events.find_merges`.

    Returns
    -------
    ValidityReport
    """
    from tqdm.auto import tqdm

    from svo_infer.infer.samplers import as_sampler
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
    if not 2 <= int(min_length) <= int(length):
        raise ValueError(
            f"validate_merges: min_length must be between 2 and length = {length}, got {min_length}"
        )
    p0 = as_prior(prior, scalar=True, where="validate_merges")
    spec = as_spec(likelihood, reward, where="validate_merges")
    smp = None if isinstance(sampler, str) and sampler == "grid" else as_sampler(sampler, "validate_merges")
    opts = dict(
        length=int(length),
        min_length=int(min_length),
        stride=int(stride),
        early_s=float(early_s),
        desired_speed=desired_speed,
        compare=bool(compare),
        compare_stride=int(compare_stride),
        seed=int(seed),
        progress=progress,
        sampler=smp,
    )
    parts = [
        _estimate_table(t, e, spec, p0, opts, merge_options)
        for t, e in tqdm(
            list(zip(tables, evs, strict=True)),
            desc="validate",
            unit="table",
            disable=not progress or len(tables) < 2,
        )
    ]
    events = pd.concat([p[0] for p in parts], ignore_index=True)
    vehicles = pd.concat([p[1] for p in parts], ignore_index=True)
    counts: dict = {}
    for _, _, c in parts:
        for k, v in c.items():
            counts[k] = counts.get(k, 0) + v
    counts["recordings"] = int(events["recording"].nunique()) if len(events) else 0
    counts["tables"] = len(tables)
    prior_sd = float(p0.stddev)
    metrics, roc = {}, {}
    for key in ("pre", "early"):
        why = _left_out(events, key, int(min_length))
        events[f"left_out_{key}"] = why
        metrics[key], curves = _metrics(
            events, key, why, int(length), k_folds, repeats, ridge, n_boot, seed, prior_sd
        )
        for name, curve in curves.items():
            if name == "baseline":  # the kinematic baseline: drawn once (from the pre events)
                roc.setdefault("kinematic baseline (CV)", curve)
            else:
                roc[f"{name} ({key})"] = curve
    counts["left_out"] = dict(metrics["pre"]["left_out"])
    counts["used"] = metrics["pre"]["n"]
    settings = {
        **{k: v for k, v in opts.items() if k not in ("progress", "desired_speed", "sampler")},
        "sampler": "grid" if smp is None else json.dumps(smp.to_dict(), default=float),
        "desired_speed": desired_speed
        if isinstance(desired_speed, (str, float, int, type(None)))
        else "given",
        "k_folds": int(k_folds),
        "repeats": int(repeats),
        "ridge": float(ridge),
        "n_boot": int(n_boot),
        "baseline": list(BASELINE),
        "weak_data_kl": WEAK_DATA_KL,
        "distance": float(merge_options.get("distance", 40.0)),
        "merge_options": {k: float(v) for k, v in merge_options.items()},
        "prior": {
            "loc": float(p0.loc),
            "scale": float(p0.scale),
            "low": float(p0.low),
            "high": float(p0.high),
            "sd": prior_sd,
        },
        "likelihood": {"laplace": spec.laplace, "actions": spec.actions, "scoring": spec.scoring},
        "pooling": "exact posterior of each window set (overlap='share'); its mean",
        "gain_interval": "stratified bootstrap over events of the per-event held-out gains",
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
