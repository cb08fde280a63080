"""Constraints are not preferences: actions at a safety or physical bound are censored."""

from __future__ import annotations

import math

import pytest
import torch
from _windows import synthetic_windows

import svo_infer as svo
from svo_infer.model.constraints import ConstraintRule


def test_safety_bound_is_the_idm_interaction_term():
    """The bound against the same-lane leader equals the IDM formula computed by hand."""
    w = synthetic_windows(4, seed=0)  # a leader ~25 m ahead in the ego's lane, +0 m/s
    rule = ConstraintRule()
    a_safe = rule.safety_bound(w)
    s0 = w.states[:, 0]
    nb = w.neighbours[:, 0, 0]  # the first neighbour is the leader (offset +25 m, same lane)
    gap = nb[:, 0] - s0[:, 0] - 0.5 * (w.ego_size[:, 0] + w.neighbour_size[:, 0, 0])
    v, dv = s0[:, 2], s0[:, 2] - nb[:, 2]
    s_star = 1.5 + torch.clamp(v * 0.8 + v * dv / (2 * math.sqrt(2.0 * 3.0)), min=0)
    torch.testing.assert_close(a_safe, 2.0 * (1 - (s_star / gap) ** 2))


def test_censored_windows_carry_no_likelihood_and_are_reported():
    w = synthetic_windows(6, seed=1)
    rule = ConstraintRule()
    # make windows 1 and 4 brake exactly at their safety bound, window 2 at the braking limit
    actions = w.actions.clone()
    a_safe = rule.safety_bound(w)
    actions[1, 0, 0] = a_safe[1]
    actions[4, 0, 0] = a_safe[4]
    actions[2, 0, 0] = -9.0
    from dataclasses import replace

    w = replace(w, actions=actions)
    flags = rule.flags(w)
    expect = torch.zeros(6, dtype=torch.bool)
    expect[[2]] = True
    binding = a_safe < rule.binding
    expect[[1, 4]] = binding[[1, 4]]
    assert torch.equal(flags["censored"], expect)
    spec = svo.LikelihoodSpec(scoring="first-action", censor=rule)
    lik = spec.build(w)
    alpha = torch.linspace(-1.5, 3.1, 9, dtype=torch.float64)[:, None].expand(-1, 6)
    ll = lik(alpha, with_grad=False)
    assert (ll[:, expect] == 0).all() and (ll[:, ~expect] != 0).all()
    assert lik.diagnostics()["n_censored"] == int(expect.sum())
    post = svo.estimate(w, likelihood=spec, progress=False, warn=False)
    assert post.summary()["censored"].tolist() == expect.tolist()
    with pytest.raises(ValueError, match="first-action"):
        svo.LikelihoodSpec(scoring="window", censor=rule)


@pytest.mark.slow
def test_safety_layer_caps_are_found_on_the_simulator():
    """The simulator's safety layer lowers planned accelerations to the same IDM bound: the rule
    finds those steps (α = 0 drivers behind a slower leader)."""
    from svo_infer.sim import Vehicle, simulate

    vehicles = []
    for j in range(4):
        x0 = 800.0 * j
        vehicles += [Vehicle(vehicle_id=3 * j + 1, x=x0, vx=25.0, lane=2, desired_speed=30.0, controller="maxent"),
                     Vehicle(vehicle_id=3 * j + 2, x=x0 + 30.0, vx=20.0, lane=2, desired_speed=20.0, controller="idm")]
    tracks, _ = simulate(vehicles, duration=8.0, hz=5, seed=0)
    n_cap = tracks.attrs["safety_interventions"]
    wins = svo.windows(tracks, vehicle_id=[1, 4, 7, 10], stride=1, desired_speed=30.0)
    share = float(ConstraintRule().flags(wins)["censored"].double().mean())
    print(f"safety interventions {n_cap}; censored share of windows {share:.2f}")
    assert n_cap > 0 and share > 0.5
