"""The validity report (svo_infer.analysis.validity): its statistics, its pooled posterior, and the report
on simulated merges written as INTERACTION files — where the lag drivers' yielding depends on
their SVO (mode "svo") and where it does not (mode "coin": M's side is a coin flip).

Seeds and sizes are fixed in advance (seed 0, 40 merges per file); the figures each run gives are
printed (pytest -s) and quoted in docs, not tuned."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch
from scipy import optimize
from scipy.special import expit

import svo_infer as svo
import svo_infer.data as D
from svo_infer.analysis.merge_estimates import _pooled
from svo_infer.analysis.statistics import (
    auc,
    cross_validate,
    fit_logistic,
    predict_logistic,
    roc_curve,
)
from svo_infer.cli import main
from svo_infer.sim.merges import curved_merge_pairs, merge_pairs, pairs_reward

N_PAIRS = 40


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread: the planners' small tensors run ~100x slower with contended threads."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# ---------------------------------------------------------------------------- statistics
def test_auc_is_the_pairwise_probability_with_ties_half():
    rng = np.random.default_rng(0)
    s = rng.integers(0, 5, 40).astype(float)  # many ties
    y = rng.random(40) < 0.4
    pairs = [(a > b) + 0.5 * (a == b) for a in s[y] for b in s[~y]]
    assert auc(s, y) == pytest.approx(np.mean(pairs))
    assert auc(-s, y) == pytest.approx(1 - np.mean(pairs))
    assert math.isnan(auc(s, np.ones(40, bool)))
    fpr, tpr = roc_curve(s, y)
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0.0, 0.0, 1.0, 1.0)
    assert (np.diff(fpr) >= 0).all() and (np.diff(tpr) >= 0).all()
    assert np.trapezoid(tpr, fpr) == pytest.approx(auc(s, y))  # ties: the diagonal step, ½


def test_logistic_regression_is_the_penalised_maximum_likelihood():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(60, 2)) * [3.0, 0.5] + [1.0, -2.0]
    y = (rng.random(60) < expit(0.8 * X[:, 0] - 2.0 * X[:, 1] - 4.0)).astype(float)
    m = fit_logistic(X, y, ridge=0.5)
    assert m["converged"]
    Z = np.c_[np.ones(60), (X - X.mean(0)) / X.std(0)]

    def nll(w):
        eta = Z @ w
        return np.sum(np.logaddexp(0, eta) - y * eta) + 0.25 * np.sum(w[1:] ** 2)

    ref = optimize.minimize(nll, np.zeros(3), method="BFGS", options={"gtol": 1e-10}).x
    assert np.allclose(m["coef"], ref, atol=1e-5)
    assert np.allclose(predict_logistic(m, X), expit(Z @ ref), atol=1e-6)


def test_cross_validation_scores_out_of_fold():
    rng = np.random.default_rng(2)
    x = rng.normal(size=50)
    y = rng.random(50) < expit(3 * x)
    cv = cross_validate(
        {"null": np.zeros((50, 0)), "x": x[:, None], "noise": rng.normal(size=(50, 1))},
        y,
        k_folds=5,
        repeats=5,
        seed=0,
    )
    assert cv["k"] == 5
    for name in ("null", "x", "noise"):
        assert ((cv[name]["prob"] > 0) & (cv[name]["prob"] < 1)).all()
    # the null model's held-out probability is the training folds' rate (close to the mean)
    assert np.allclose(cv["null"]["prob"], y.mean(), atol=0.1)
    assert cv["x"]["loss"].mean() < cv["null"]["loss"].mean() < cv["noise"]["loss"].mean() + 0.05
    with pytest.raises(ValueError, match="2 events of each"):
        cross_validate({"x": x[:, None]}, np.r_[True, np.zeros(49, bool)])


def test_pooled_posterior_is_the_exact_track_row():
    """The pooled SVO of a window set = track_windows(update="exact") at its last window."""
    tracks, _, pairs = merge_pairs(2, seed=0, duration=9.0)
    t5 = D.resample(tracks, hz=5)
    wins = svo.windows(t5, vehicle_id=[1, 11], length=15, stride=1)
    spec = svo.LikelihoodSpec(reward=pairs_reward(), actions="longitudinal")
    prior = svo.default_prior()
    lik = spec.build(wins, float(prior.low), float(prior.high))
    sets = [np.flatnonzero(np.asarray(wins.vehicle_id) == v)[3:17] for v in (1, 11)]
    mean, sd = _pooled(wins, lik, sets, prior, seed=0)
    for k, rows in enumerate(sets):
        ref = svo.track_windows(
            wins[rows], update="exact", likelihood=spec, sampler="grid", progress=False
        )
        last = ref.table.iloc[-1]
        assert mean[k] == pytest.approx(last["mean"], abs=1e-6)
        assert sd[k] == pytest.approx(last["sd"], abs=1e-6)


# ---------------------------------------------------------------------------- the report
def _files(root, mode):
    """40 merges of ``mode`` (seed 0) on a curved road as an INTERACTION csv + lanelet2 map, the
    drivers' reward.json and the simulator's truth about each pair."""
    sc = curved_merge_pairs(N_PAIRS, seed=0, mode=mode)
    name = f"DR_SIM_MergePairs{mode.capitalize()}"
    csv, osm = D.write_interaction(
        sc["world"],
        root / "recorded_trackfiles" / name / "vehicle_tracks_000.csv",
        root / "maps" / f"{name}.osm",
        sc["lanelets"],
    )
    reward = root / "reward.json"
    pairs_reward().save(reward)
    return csv, osm, reward, sc["pairs"]


def _roles(events, pairs):
    m = events.merge(pairs, on="merging_id", suffixes=("", "_true"), validate="1:1")
    assert len(m) == len(pairs) == N_PAIRS
    assert (m["lag_id"] == m["lag_id_true"]).all()
    assert (m["yielded"].astype(bool) == m["yielded_true"]).all()
    return m


def test_validate_cli_where_yielding_depends_on_svo(tmp_path, capsys):
    csv, osm, reward, pairs = _files(tmp_path, "svo")
    out = tmp_path / "out"
    rc = main(
        [
            "validate",
            str(csv),
            "--map",
            str(osm),
            "--reward",
            str(reward),
            "--actions",
            "longitudinal",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    text = capsys.readouterr().out
    with capsys.disabled():
        print("\n" + text)
    assert rc == 0
    assert "AUC SVO alone" in text and "gain of SVO" in text and "merging vs non-merging" in text
    rep = json.loads((out / "validity.json").read_text())
    events = pd.read_csv(out / "events.csv")
    m = _roles(events, pairs)
    # the estimate follows the truth (rank correlation) and predicts who yields
    assert m[["alpha", "alpha_pre"]].corr("spearman").iloc[0, 1] > 0.8
    for key in ("pre", "early"):
        r = rep["metrics"][key]
        assert r["n"] == N_PAIRS and r["n_yield"] >= 5 and r["n_merge_behind"] >= 5
        assert r["auc_svo"] >= 0.7, r
        assert r["gain"] > 2 * r["gain_se"], r  # SVO adds to the kinematic baseline
    assert (out / "validity.png").stat().st_size > 20_000
    assert set(pd.read_csv(out / "vehicles.csv")["group"]) == {"merging", "non_merging"}


def test_validate_where_yielding_does_not_depend_on_svo(tmp_path):
    csv, osm, reward, pairs = _files(tmp_path, "coin")
    tracks = svo.read_tracks(csv, map_osm=osm)
    rep = svo.validate_merges(
        tracks,
        likelihood=svo.LikelihoodSpec(reward=svo.RewardModel.load(reward), actions="longitudinal"),
        compare=False,
    )
    print("\n" + rep.text())
    _roles(rep.events, pairs)
    for key in ("pre", "early"):
        r = rep.metrics[key]
        assert r["n"] == N_PAIRS and r["n_yield"] >= 5 and r["n_merge_behind"] >= 5
        # 20 vs 20 events: the AUC's sd under no association is ≈ 0.09
        assert abs(r["auc_svo"] - 0.5) <= 0.25, r
        assert r["gain"] < 0.05, r
    assert rep.vehicles.empty and rep.comparison == {"n_merging": 0, "n_non_merging": 0}
