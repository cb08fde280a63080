"""The metrics of the validity report (:mod:`svo_infer.analysis.validity`, whose module
docstring defines them): why events are left out, the AUCs and the cross-validated log-loss gain
with their intervals, how far the posteriors moved from the prior, the verdict in words, and the
merging vs non-merging comparison."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from svo_infer.analysis.statistics import (
    auc,
    bootstrap_auc,
    bootstrap_mean,
    cross_validate,
    fit_logistic,
    roc_curve,
    wilson_interval,
)
from svo_infer.infer.estimate import WEAK_DATA_KL

__all__ = ["BASELINE", "LEFT_OUT"]


#: the kinematic baseline's features (event columns): gap [m], relative speed [m/s] and the
#: difference of the times to the conflict point [s], all at the interaction start
BASELINE = ("dx_start", "dv_start", "dt_conflict")

#: why an event is left out of a set, in the order they are tested (the first that applies)
LEFT_OUT = {
    "lag": "no lag vehicle within the interaction distance (outcome none)",
    "outcome": "outcome unknown",
    "short": "the lag vehicle is seen for fewer than {min_length} consecutive frames (5 Hz) up to "
    "the crossing",
    "early": "no window of the lag vehicle ends between the interaction start and the crossing",
    "estimate": "no finite posterior for the lag vehicle",
    "kinematics": "kinematics unknown at the interaction start (dx_start, dv_start or dt_conflict)",
}


def _left_out(events: pd.DataFrame, key: str, min_length: int) -> np.ndarray:
    """Per event, why it is left out of set ``key`` (:data:`LEFT_OUT`, its first applicable
    reason) or ``""`` when it is used."""
    n = len(events)
    why = np.full(n, "", dtype=object)
    if not n:
        return why
    tests = [
        ("lag", ~(events["lag_id"] > 0)),
        ("outcome", events["yielded"].isna()),
        ("short", events["frames_before"] < min_length),
        ("early", events[f"n_{key}"].fillna(0) <= 0) if key == "early" else None,
        ("estimate", ~np.isfinite(events[f"alpha_{key}"].to_numpy(np.float64))),
        ("kinematics", events[list(BASELINE)].isna().any(axis=1)),
    ]
    for t in tests:
        if t is None:
            continue
        name, mask = t
        mask = np.asarray(mask, bool) & (why == "")
        why[mask] = LEFT_OUT[name].format(min_length=min_length)
    if key != "early":  # a pre set is empty only for want of frames: say so rather than "estimate"
        none = (events[f"n_{key}"].fillna(0) <= 0).to_numpy() & (why == LEFT_OUT["estimate"])
        why[none] = LEFT_OUT["short"].format(min_length=min_length)
    return why


def _metrics(events, key, why, length, k_folds, repeats, ridge, n_boot, seed, prior_sd):
    col = f"alpha_{key}"
    use = why == ""
    ev = events[use]
    y = ev["yielded"].astype(bool).to_numpy()
    a = ev[col].to_numpy(np.float64)
    reasons = pd.Series(why[~use]).value_counts()
    short = ev[f"length_{key}"].to_numpy(np.float64) < length
    m = {
        "n": int(len(ev)),
        "n_yield": int(y.sum()),
        "n_merge_behind": int((~y).sum()),
        "n_short": int(short.sum()),
        "n_short_yield": int((short & y).sum()),
        "n_short_merge_behind": int((short & ~y).sum()),
        "n_start_censored": int(ev["start_censored"].fillna(False).astype(bool).sum())
        if "start_censored" in ev.columns
        else 0,
        "events": int(len(events)),
        "left_out": {str(k): int(v) for k, v in reasons.items()},
    }
    m.update(_information(events, key, prior_sd))
    if min(m["n_yield"], m["n_merge_behind"]) < 2:
        m["reason"] = (
            f"needs at least 2 events of each outcome (have {m['n_yield']} yield, "
            f"{m['n_merge_behind']} merge behind)"
        )
        m["verdict"], m["no_information"] = _verdict(m), bool(m.get("posteriors_prior", False))
        return m, {}
    rng = np.random.default_rng(seed)
    m["auc_svo"] = auc(a, y)
    m["auc_svo_low"], m["auc_svo_high"] = bootstrap_auc(a, y, int(n_boot), rng)
    from scipy import stats

    m["p_mannwhitney"] = float(stats.mannwhitneyu(a[y], a[~y], alternative="two-sided").pvalue)
    Xb = ev[list(BASELINE)].to_numpy(np.float64)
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
    m["auc_base_low"], m["auc_base_high"] = bootstrap_auc(
        cv["baseline"]["prob"], y, int(n_boot), rng
    )
    m["auc_full"] = auc(cv["full"]["prob"], y)
    m["auc_full_low"], m["auc_full_high"] = bootstrap_auc(cv["full"]["prob"], y, int(n_boot), rng)
    for name in ("null", "baseline", "full"):
        m[f"logloss_{'base' if name == 'baseline' else name}"] = float(cv[name]["loss"].mean())
    d = cv["baseline"]["loss"] - cv["full"]["loss"]
    m["gain"] = float(d.mean())
    m["gain_se"] = float(d.std(ddof=1) / math.sqrt(len(d)))
    m["gain_low"], m["gain_high"] = bootstrap_mean(d, y, int(n_boot), rng)
    full = fit_logistic(Xf, y, ridge)
    m["coef_alpha"] = float(full["coef"][-1] / full["sd"][-1])
    m["no_information"] = bool(
        (m["auc_svo_low"] <= 0.5 <= m["auc_svo_high"] and m["gain_low"] <= 0.0)
        or m.get("posteriors_prior", False)
    )
    m["verdict"] = _verdict(m)
    curves = {
        "SVO alone": (*roc_curve(a, y), m["auc_svo"]),
        "baseline": (*roc_curve(cv["baseline"]["prob"], y), m["auc_base"]),
        "baseline + SVO (CV)": (*roc_curve(cv["full"]["prob"], y), m["auc_full"]),
    }
    return m, curves


def _information(events, key, prior_sd) -> dict:
    """How far the lag drivers' pooled posteriors of set ``key`` moved from the prior: over the
    events with an estimate, the share with ``kl_data > WEAK_DATA_KL`` (Wilson 95 % interval),
    the median ``kl_data`` [nats] and the median posterior sd against the prior's [rad]."""
    kl = events[f"kl_{key}"].to_numpy(np.float64)
    sd = events[f"sd_{key}"].to_numpy(np.float64)
    ok = np.isfinite(kl)
    n = int(ok.sum())
    k = int((kl[ok] > WEAK_DATA_KL).sum())
    lo, hi = wilson_interval(k, n)
    out = {
        "n_estimated": n,
        "n_informative": k,
        "share_informative": k / n if n else math.nan,
        "share_informative_low": lo,
        "share_informative_high": hi,
        "median_kl_data": float(np.median(kl[ok])) if n else math.nan,
        "median_sd": float(np.median(sd[ok])) if n else math.nan,
        "prior_sd": prior_sd,
    }
    # "posteriors = prior": fewer than half of them informative, beyond the interval's doubt
    out["posteriors_prior"] = bool(n and hi < 0.5)
    return out


def _verdict(m: dict) -> str:
    """The report's sentence on whether SVO carries information (module docstring)."""
    L = []
    if m.get("n_estimated"):
        post = (
            f"{m['n_informative']} of {m['n_estimated']} lag drivers' posteriors "
            f"({100 * m['share_informative']:.0f} %, 95 % {100 * m['share_informative_low']:.0f}–"
            f"{100 * m['share_informative_high']:.0f} %) differ from the prior (kl_data > "
            f"{WEAK_DATA_KL:g} nats; median kl_data {m['median_kl_data']:.3f} nats; median sd "
            f"{m['median_sd']:.2f} vs prior sd {m['prior_sd']:.2f} rad)"
        )
        if m["posteriors_prior"]:
            L.append(f"The posteriors equal the prior: only {post}, so the SVO estimates carry no "
                     "information about the drivers.")
        else:
            L.append(post[0].upper() + post[1:] + ".")
    if "auc_svo" not in m:
        return " ".join(L)
    auc_in = m["auc_svo_low"] <= 0.5 <= m["auc_svo_high"]
    gain_in = m["gain_low"] <= 0.0  # covers 0, or lies below it (SVO only adds noise)
    nums = (
        f"AUC of SVO {m['auc_svo']:.2f} (95 % {m['auc_svo_low']:.2f}–{m['auc_svo_high']:.2f}), "
        f"held-out log-loss gain over the kinematic baseline {m['gain']:+.3f} nats/event (95 % "
        f"{m['gain_low']:+.3f} to {m['gain_high']:+.3f})"
    )
    if auc_in and gain_in:
        where = "covers 0" if m["gain_high"] >= 0 else "lies below 0 (adding SVO only adds noise)"
        L.append(f"SVO carries no information about who yields: {nums}; the AUC interval covers "
                 f"0.5 and the gain interval {where}.")
    elif not auc_in and m["auc_svo_low"] > 0.5 and m["gain_low"] > 0:
        L.append(f"SVO predicts who yields, beyond the kinematics: {nums}.")
    elif not auc_in and m["auc_svo_low"] > 0.5:
        L.append(f"SVO alone ranks who yields, but adds no measurable information to the "
                 f"kinematic baseline: {nums}.")
    elif m["gain_low"] > 0:
        L.append(f"SVO adds to the kinematic baseline although its AUC alone is not above "
                 f"0.5: {nums}.")
    else:
        L.append(f"SVO does not predict that the lag driver yields: {nums}.")
    return " ".join(L)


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
