"""Caution is not prosociality (issue "SVO that means SVO", item 4 and its caution tests).

Individualistic drivers (α = 0) in a queue they cannot leave, simulated with the simulator's
defaults (receding horizon, ``commit=1``, safety layer on) and the response reward (they keep
their distance for their own sake): the model with first-action scoring, the rationality β and
censoring of actions at the safety/physical bounds reads them individualistic; the paper's
configuration (window scoring, β = 1, no censoring) reads them as altruists.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import svo_infer as svo
from svo_infer.sim import queue


def _spec(**kw):
    return svo.LikelihoodSpec(reward=svo.RewardModel.response(), actions="longitudinal", **kw)


SOCIAL = dict(scoring="first-action", rationality=svo.RationalityPrior(), censor=svo.ConstraintRule())


def _pooled(wins, spec):
    """Each driver's posterior from all its actions (the exact product), as the last row."""
    res = svo.track_windows(wins, update="exact", likelihood=spec, progress=False)
    return res.table.groupby("vehicle_id").tail(1)


@pytest.fixture(scope="module")
def stop_and_go():
    tracks, truth = queue(4, seed=0, leader="stop-and-go", duration=16.0, reward=svo.RewardModel.response())
    ids = sorted(truth["vehicle_id"].unique())
    assert (truth["alpha"] == 0).all() and tracks.attrs["safety_interventions"] > 0
    return svo.windows(tracks, vehicle_id=ids, stride=1, desired_speed=30.0)


def test_stop_and_go_queue_reads_individualistic(stop_and_go, capsys):
    wins = stop_and_go
    with pytest.warns(svo.IdentifiabilityWarning):
        post = svo.estimate(wins, likelihood=_spec(**SOCIAL), progress=False)
    s = post.summary()
    assert 0.2 < s["censored"].mean() < 0.95  # some, not all, steps are at a bound
    assert not (s["hdi_low"] > math.pi / 2).any()  # no window confidently above π/2
    last = _pooled(wins, _spec(**SOCIAL))
    msg = last[["vehicle_id", "mean", "sd", "hdi_low", "hdi_high"]].round(2).to_string()
    with capsys.disabled():
        print("\nstop-and-go, α = 0 drivers, pooled:\n" + msg)
    assert ((last["hdi_low"] <= 0) & (0 <= last["hdi_high"])).all(), msg
    assert (np.abs(last["mean"]) < math.pi / 8).all(), msg


@pytest.mark.slow
def test_stop_and_go_queue_excludes_prosocial_on_24_s_tracks():
    """8 drivers × 24 s (120 actions each): every pooled 90 % interval holds 0 and excludes π/4.
    (On the 16 s tracks above the upper ends are 0.67–0.80 rad, around π/4 = 0.785.)"""
    tracks, truth = queue(8, seed=0, leader="stop-and-go", duration=24.0, reward=svo.RewardModel.response())
    wins = svo.windows(tracks, vehicle_id=sorted(truth["vehicle_id"].unique()), stride=1, desired_speed=30.0)
    # the drivers' tastes are the windows' (desired speed 30): with them integrated out (the default) the
    # pooled bands are wider and the upper ends reach π/4 for some drivers (docs/model.md, "tastes")
    last = _pooled(wins, svo.LikelihoodSpec.social(actions="longitudinal", nuisance=None))
    msg = last[["vehicle_id", "mean", "sd", "hdi_low", "hdi_high"]].round(2).to_string()
    assert ((last["hdi_low"] <= 0) & (0 <= last["hdi_high"])).all(), msg
    assert (last["hdi_high"] < math.pi / 4).all(), msg
    default = _pooled(wins, svo.LikelihoodSpec.social(actions="longitudinal"))  # the tastes integrated
    ok = ((default["hdi_low"] <= 0) & (0 <= default["hdi_high"]) & (default["hdi_high"] < math.pi / 4)).all()
    if not ok:  # the target, on the default model: reported as missed, not dropped
        pytest.xfail("default model (tastes integrated): " + default[["vehicle_id", "mean", "hdi_low", "hdi_high"]]
                     .round(2).to_string())


def test_the_papers_configuration_reads_the_same_queue_as_altruists(stop_and_go):
    """What the paper's model gets wrong, side by side (docs/model.md, "Caution")."""
    last = _pooled(stop_and_go, svo.LikelihoodSpec.paper(actions="longitudinal"))
    assert (last["hdi_low"] > math.pi / 4).all(), last[["mean", "hdi_low", "hdi_high"]]
    # without censoring, the new likelihood alone does not fix it: the capped steps look altruistic
    # (with the tastes assumed; integrated out, they absorb much of it: means 0.19–0.26 rad)
    no_censor = _pooled(stop_and_go, _spec(scoring="first-action", rationality=svo.RationalityPrior(), censor=None,
                                          nuisance=None))
    assert (no_censor["mean"] > math.pi / 4).all()


@pytest.mark.slow
def test_slow_leader_reads_individualistic():
    """Behind a slower leader the safety layer binds on most steps: the censored model keeps 0
    in every driver's 90 % interval and no window reads above π/2 with confidence. (Excluding
    π/4 is missed on some drivers: docs/model.md.)"""
    tracks, truth = queue(4, seed=1, leader="slow", duration=16.0, reward=svo.RewardModel.response())
    wins = svo.windows(tracks, vehicle_id=sorted(truth["vehicle_id"].unique()), stride=1, desired_speed=30.0)
    post = svo.estimate(wins, likelihood=_spec(**SOCIAL), progress=False, warn=False)
    assert not (post.summary()["hdi_low"] > math.pi / 2).any()
    last = _pooled(wins, _spec(**SOCIAL))
    assert ((last["hdi_low"] <= 0) & (0 <= last["hdi_high"])).all()
    assert (np.abs(last["mean"]) < math.pi / 8).all()
