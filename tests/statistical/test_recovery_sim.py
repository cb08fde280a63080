"""Recovery of known SVO on the simulator's drivers (issue: "Tests against truth").

Drivers with α ∈ {−π/4, 0, π/4, π/2, 3π/4} on a free lane with a follower behind and a car in
the next lane; the simulator executes each sampled MaxEnt plan for a whole window
(``commit=14``) so that windows aligned with the plans are draws of the window-level model,
and no safety-layer intervention occurs (checked). The reward is the default × 10 (less noisy
drivers); the estimator scores the longitudinal actions given the (scripted) lateral ones.

With receding-horizon drivers (``commit=1``) or safety-layer braking, the window likelihood is
misspecified and recovery degrades; docs/model.md records the figures measured.
"""

from __future__ import annotations

import math

import pandas as pd
from conftest import informative_reward
from scipy.stats import spearmanr

import svo_infer as svo
from svo_infer.sim import Vehicle, simulate

ALPHAS = [-math.pi / 4, 0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4]
REWARD = informative_reward()  # the "10× reward" (tests/conftest.py)


def _site(seed):
    vehicles, vid = [], 1
    for j, a in enumerate(ALPHAS):
        for r in range(4):
            x0 = j * 2000.0 + r * 500.0
            vehicles += [
                Vehicle(vehicle_id=vid, x=x0, vx=25.0, lane=2, desired_speed=30.0, controller="maxent", alpha=a),
                Vehicle(vehicle_id=vid + 1, x=x0 - 25.0, vx=25.0, lane=2, desired_speed=25.0, controller="idm"),
                Vehicle(vehicle_id=vid + 2, x=x0 + 10.0, vx=24.0, lane=1, desired_speed=24.0, controller="idm"),
            ]
            vid += 3
    tracks, truth = simulate(vehicles, duration=14 * 0.2 * 3 + 0.2, hz=5, seed=seed, commit=14, reward=REWARD)
    assert tracks.attrs["safety_interventions"] == 0
    return tracks, truth


def test_recovery_on_simulated_drivers():
    rows = []
    for seed in (0, 1):
        tracks, truth = _site(seed)
        alpha = truth.groupby("vehicle_id")["alpha"].first()
        wins = svo.windows(tracks, vehicle_id=list(alpha.index), stride=14, desired_speed=30.0)
        # window-level drivers with β = 1: the window likelihood is their own model
        spec = svo.LikelihoodSpec(reward=REWARD, actions="longitudinal", scoring="window", rationality=None,
                                  nuisance=None)  # the drivers' own tastes are the windows' (desired speed 30)
        post = svo.estimate(wins, likelihood=spec, progress=False)
        table = post.summary()
        table["truth"] = table["vehicle_id"].map(alpha)
        rows.append(table)
    table = pd.concat(rows)
    covered = (table["hdi_low"] <= table["truth"]) & (table["truth"] <= table["hdi_high"])
    rho = spearmanr(table["mean"], table["truth"]).statistic
    means = table.groupby("truth")["mean"].mean().round(2).tolist()
    print(f"recovery on {len(table)} simulated windows: 90 % HDI coverage {covered.mean():.2f}, "
          f"Spearman {rho:.2f}, mean per true α {means}")
    assert covered.mean() >= 0.8
    assert rho >= 0.8
