"""On-ramp merges whose outcome does (or, in a control, does not) depend on the lag driver's SVO.

Each merge is a *pair*: a MaxEnt lag driver F in lane 2 (the target lane) with a known SVO α,
and a merging vehicle M beside it in lane 3 (an on-ramp that ends ``ramp_length`` metres
downstream). M is rule-based (below); F plans with the estimator's reward ``R_α``
(:mod:`svo_infer.sim.planner`), so F's response to M — and through it who goes first — follows
from α:

* ``proximity`` (in ``R_g``) penalises closeness to every neighbour, M included (its lateral
  weight is ``exp(-3.7²/(2·2.6²)) ≈ 0.36`` for M in the adjacent lane, 1 once M is in F's lane).
  A prosocial F (sin α > 0) slightly behind M therefore drops back and opens the gap M needs
  (F yields); an individualistic F (α ≈ 0) holds its speed, and a competitive F (sin α < 0)
  stays close to M, so M has to brake for the end of its lane and merge behind F.
* M's gap acceptance (every step from ``t = earliest_s`` = 3 s while M is on the ramp): M starts a
  minimum-jerk lane change of ``lane_change_s`` seconds into lane 2 when the bumper gap to the
  nearest lane-2 vehicle ahead is at least ``2 + 0.3 v_M + 1.0 max(0, v_M - v_ahead)`` [m]
  and the gap to the nearest one behind at least ``2 + 0.3 v_behind + 1.5 max(0, v_behind -
  v_M)`` [m] (speeds in m/s). Its centre crosses the lane boundary half-way through.
* M's speed: IDM (:data:`~svo_infer.sim.idm.IDM_DEFAULTS`) toward its initial speed with its
  leader in its corridor, plus, on the ramp within ``wall_m`` (50 m) of the ramp's end, the
  IDM response to a standing obstacle at the end (so M slows down, lets F pass and merges
  behind it when no gap opens).

Per pair ``k`` (ids ``10k + 1 ...``): F = ``10k+1`` at ``x = k·spacing``, ``v = speed`` [m/s],
desired speed ``speed``; M = ``10k+2`` in lane 3 at ``x_F + Δx0`` with speed ``speed + Δv0``;
an IDM leader P = ``10k+3`` 45 m ahead of F and an IDM follower B = ``10k+4`` 60 m behind it,
both in lane 2 at ``speed``. ``α ~ U(alpha_range)``, ``Δx0 ~ U(dx_range)``, ``Δv0 ~
U(dv_range)``, all drawn from ``seed``. Pairs are ``spacing`` (250) metres apart, beyond the
planners' 80 m range, so they do not interact.

Two controls, in which the outcome does not depend on α (``mode``):

* ``"blind"``: F perceives nobody (M, P, B are left out of its planning neighbours) until it
  notices M's lane change (``notice_s`` after M's decision; then it sees everyone), so before
  the decision F's actions cannot depend on how its α weighs the others. The outcome still
  depends on F's actions — its MaxEnt noise, and its speed tracking, whose weight is cos α —
  through M's gap acceptance, and a driver who happens to drop back beside M lets M in.
* ``"coin"``: F as in ``"blind"``; M's side is a coin flip (``intent``): M speeds up by
  ``coin_dv`` (4 m/s) and accepts only a gap ahead of F, or slows down by 4 m/s (−1 m/s²)
  and accepts only a gap behind F. The outcome is the coin: it depends neither on α nor on
  anything F does.

Everything else — the draws of α, Δx0, Δv0 (the same for every mode and seed) and M's rules —
is the same.

F executes every sampled plan for a whole window (``commit = 14``, as
:func:`svo_infer.sim.merge`), replanning early only when it notices M's lane change, with the
reward :func:`pairs_reward` (the merge reward, default weights × 5, with proximity × 25) and the
simulator's IDM safety layer (its interventions are counted; before the crossings they are rare:
2–8 vehicle steps in 40 merges). Give the estimator that reward and ``actions="longitudinal"``
(the lateral motion is scripted).

Measured (seed 0, 40 merges written as INTERACTION files with their map, read back;
``svo-infer validate``; tests/analysis/test_validity.py): mode ``"svo"``, AUC of the lag drivers' SVO
0.83 (windows before the crossing) and 0.84 (at the interaction start), kinematic baseline 0.83,
held-out log-loss gain of SVO +0.28 ± 0.06 nats per event; ``"coin"``, AUC 0.51 / 0.50, gain
−0.03 ± 0.01; ``"blind"``, AUC 0.81 / 0.70 and gain +0.075 ± 0.027 / +0.052 ± 0.029 although the
outcome does not depend on α: the estimate reads F's realised behaviour (a driver who happened
to drop back beside M, which let M in, looks prosocial), so predictive validity alone cannot
tell a trait from the manoeuvre that settles the order.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import torch

from svo_infer.data.dynamics import DT
from svo_infer.data.neighbours import assign_neighbours
from svo_infer.data.schema import finalize_tracks
from svo_infer.sim.core import (
    HORIZON,
    LANE_WIDTH,
    Vehicle,
    lane_centre,
    lateral_state,
    plan_lateral_actions,
    planning_windows,
    tracks_output,
    truth_table,
)
from svo_infer.sim.idm import IDM_DEFAULTS, SAFETY_DEFAULTS, idm_accel, leaders
from svo_infer.sim.planner import maxent_plan
from svo_infer.sim.scenarios import merge_reward

__all__ = [
    "merge_pairs",
    "curved_merge_pairs",
    "pairs_reward",
    "MODES",
    "PAIR_ROLES",
    "PROXIMITY_SCALE",
]

MODES = ("svo", "blind", "coin")
PAIR_ROLES = {"lag": 1, "merging": 2, "leader": 3, "follower": 4}  # id = 10 k + role
_LEADER_DX = 45.0  # [m] P ahead of F
_FOLLOWER_DX = -60.0  # [m] B behind F


PROXIMITY_SCALE = 25.0  # the lag drivers' proximity weight: the merge reward's × 25


def pairs_reward():
    """The lag drivers' reward: :func:`~svo_infer.sim.merge_reward` (default weights × 5) with
    the ``proximity`` weight × :data:`PROXIMITY_SCALE` (6 × 5 × 25 = 750, against effort 25).

    With the merge reward alone a prosocial F beside M drops back by less than 1 m in 7 s
    (effort, weight 25 per (m/s²)², outweighs the proximity gradient), too little for any
    merge to depend on α; with this weight an F at α = 1.4 rad opens a 6 m gap in 6 s while an
    F at α = 0 holds its speed. Give the estimator the same reward (``reward.json``)."""
    from svo_infer.model.reward import RewardModel

    w = dict(merge_reward().weights)
    w["proximity"] *= PROXIMITY_SCALE
    return RewardModel(weights=w)


def _front_gap_needed(v_m, v_a):
    """M's accepted bumper gap [m] to the lane-2 vehicle ahead (speeds [m/s])."""
    return 2.0 + 0.3 * v_m + 1.0 * max(0.0, v_m - v_a)


def _rear_gap_needed(v_m, v_b):
    """M's accepted bumper gap [m] to the lane-2 vehicle behind (speeds [m/s])."""
    return 2.0 + 0.3 * v_b + 1.5 * max(0.0, v_b - v_m)


def _safety_cap_each(a_planned, v, gap, dv, safety):
    """The simulator's safety layer (:mod:`svo_infer.sim.idm`) per driver: (a, hit mask)."""
    if safety is None:
        return a_planned, np.zeros(len(a_planned), bool)
    a_safe = idm_accel(v, np.inf, gap, dv, safety, free_term=False)
    hit = a_planned > a_safe + 1e-9
    return np.where(hit, a_safe, a_planned), hit


def _lane_table(recording, n_pairs, spacing, ramp_end, S):
    """The lanes as a lane table (``attrs["lanes"]``, as the map loaders give): lanes 1 and 2
    along the whole road (``through``), lane 3 from 40 m behind each pair's F to its ramp's
    end (``through`` False: the lane ends)."""
    lo, hi = float(S[..., 0].min()) - 50.0, float(S[..., 0].max()) + 50.0
    rows = [(1, lo, hi), (2, lo, hi)]
    rows += [(3, p * spacing - 40.0, float(ramp_end[p])) for p in range(n_pairs)]
    return {
        "recording": [recording] * len(rows),
        "lane_id": [r[0] for r in rows],
        "s_start": [r[1] for r in rows],
        "s_end": [r[2] for r in rows],
        "d_centre": [float(lane_centre(r[0])) for r in rows],
        "width": [LANE_WIDTH] * len(rows),
        "lanelet_id": [0] * len(rows),
        "through": [r[0] != 3 for r in rows],
    }


def merge_pairs(
    n_pairs: int = 12,
    seed: int = 0,
    *,
    mode: str = "svo",
    alpha_range=(-math.pi / 4, math.pi / 2),
    dx_range=(-4.0, 14.0),
    dv_range=(-1.0, 1.0),
    speed: float = 12.0,
    ramp_length: float = 200.0,
    spacing: float = 250.0,
    duration: float = 22.0,
    lane_change_s: float = 3.0,
    wall_m: float = 50.0,
    hz: float = 10.0,
    noise: float = 1.0,
    reward=None,
    commit: int = HORIZON,
    newton_steps: int = 3,
    earliest_s: float = 3.0,
    notice_s: float = 0.6,
    safety_params=None,
    antithetic: bool = True,
    coin_dv: float = 4.0,
    recording: str = "merges",
):
    """Simulate ``n_pairs`` independent on-ramp merges (module docstring).

    Parameters
    ----------
    n_pairs : number of merges (pairs of a lag driver F and a merging vehicle M).
    seed : seeds the draws of α, Δx0, Δv0 and the planners' MaxEnt noise.
    mode : ``"svo"`` (F sees M and the outcome follows from its α), ``"blind"`` or ``"coin"``
        (the controls; module docstring).
    alpha_range : (low, high) [rad] of F's SVO, drawn uniformly (default −π/4 to π/2).
    dx_range : (low, high) [m] of M's initial offset ``x_M − x_F`` (positive: M ahead).
    dv_range : (low, high) [m/s] of M's initial speed minus F's.
    coin_dv : [m/s] in mode ``"coin"``, M's speed change to make the coin's gap.
    antithetic : pairs ``2j`` and ``2j + 1`` share ``Δx0, Δv0`` and have α and its mirror
        ``low + high − α`` (default): α is then uncorrelated with the kinematics in every
        sample, so a kinematic effect cannot pass for an SVO effect (with independent draws
        and 30 pairs, chance correlations gave the control an AUC of the true α of 0.68–0.73).
    speed : F's (and P's, B's) initial and desired speed [m/s].
    ramp_length : [m] lane 3 ends this far ahead of F's initial position.
    spacing : [m] between pairs.
    duration : [s] simulated.
    lane_change_s : [s] duration of M's minimum-jerk lane change.
    wall_m : [m] within this distance of the ramp's end M brakes for it (IDM, standing obstacle).
    hz : output rate [Hz] (10, the INTERACTION and NGSIM rate).
    noise, reward, commit, newton_steps : as :func:`svo_infer.sim.simulate` (reward default
        :func:`pairs_reward`; ``commit`` default 14: F executes each sampled plan for 14 steps,
        2.8 s, unless it notices its M's lane change first).
    earliest_s : [s] M's earliest lane-change decision (so that at least one 3 s window of F
        ends before every crossing).
    notice_s : [s] after M's lane-change decision F replans (and, in the control, starts to
        see M and the others).
    safety_params : the safety layer of F (:func:`svo_infer.sim.simulate`): None, the
        defaults; a dict; False, none. Its interventions are counted in
        ``attrs["safety_interventions"]`` and, before each pair's crossing,
        ``attrs["safety_interventions_before_crossing"]``.
    recording : recording name.

    Returns
    -------
    tracks : canonical table (:func:`svo_infer.sim.simulate`'s conventions; ``attrs`` also
        hold ``mode``, ``ramp_ends`` (pair -> x [m]), ``collisions`` (vehicle
        steps with overlapping bodies; 0 expected) and ``lanes`` (the lane table, as the map
        loaders give it: lane 3 in pieces, one per on-ramp)).
    truth : the MaxEnt drivers' α, one row per driver and frame (as ``simulate``).
    pairs : DataFrame, one row per pair: ``pair, lag_id, merging_id, leader_id,
        follower_id, alpha`` [rad] (F's), ``dx0`` [m], ``dv0`` [m/s], ``ramp_end`` [m],
        ``t_decide`` [s] (M's lane-change decision, NaN if none), ``t_cross`` [s] (M's centre
        crosses into lane 2), ``yielded`` (F behind M at ``t_cross``), ``mode``, ``intent``
        (``"ahead"``/``"behind"``: the coin, in mode ``"coin"``; else ``""``).
    """
    if n_pairs < 1:
        raise ValueError(f"merge_pairs: n_pairs must be ≥ 1, found {n_pairs}")
    if mode not in MODES:
        raise ValueError(f"merge_pairs: mode must be one of {MODES}, found {mode!r}")
    reward = pairs_reward() if reward is None else reward
    rng = np.random.default_rng(seed)
    rng_t = torch.Generator().manual_seed(int(seed))
    alphas = rng.uniform(*alpha_range, size=n_pairs)
    dx0 = rng.uniform(*dx_range, size=n_pairs)
    dv0 = rng.uniform(*dv_range, size=n_pairs)
    coin = rng.random(n_pairs) < 0.5
    if antithetic:  # pairs 2j, 2j+1: the same kinematics, α and its mirror in alpha_range
        m = n_pairs // 2 * 2
        dx0[1:m:2], dv0[1:m:2], coin[1:m:2] = dx0[0:m:2], dv0[0:m:2], coin[0:m:2]
        alphas[1:m:2] = alpha_range[0] + alpha_range[1] - alphas[0:m:2]
    intent = np.where(coin, "ahead", "behind") if mode == "coin" else np.full(n_pairs, "")
    vehicles, pair_of, role_of = [], [], []
    ramp_end = np.zeros(n_pairs)
    for k in range(n_pairs):
        base = k * spacing
        ramp_end[k] = base + ramp_length
        specs = [
            Vehicle(
                10 * k + 1,
                x=base,
                vx=speed,
                lane=2,
                desired_speed=speed,
                controller="maxent",
                alpha=float(alphas[k]),
            ),
            Vehicle(
                10 * k + 2, x=base + dx0[k], vx=speed + dv0[k], lane=3, desired_speed=speed + dv0[k]
            ),
            Vehicle(10 * k + 3, x=base + _LEADER_DX, vx=speed, lane=2, desired_speed=speed),
            Vehicle(10 * k + 4, x=base + _FOLLOWER_DX, vx=speed, lane=2, desired_speed=speed),
        ]
        for r, v in zip(("lag", "merging", "leader", "follower"), specs, strict=True):
            vehicles.append(v)
            pair_of.append(k)
            role_of.append(r)
    pair_of = np.array(pair_of)
    role_of = np.array(role_of)
    M = len(vehicles)
    ids = np.array([v.vehicle_id for v in vehicles], np.int64)
    dt, T = DT, HORIZON
    K_steps = int(round(duration / dt))
    L = np.array([v.length for v in vehicles])
    W = np.array([v.width for v in vehicles])
    v0 = np.array([v.desired_speed for v in vehicles])
    ctrl = np.flatnonzero(role_of == "lag")
    mergers = np.flatnonzero(role_of == "merging")
    idm_ix = np.flatnonzero(role_of != "lag")
    lane2_ix = np.flatnonzero(role_of != "merging")
    y2 = float(lane_centre(2))
    boundary = -2.0 * LANE_WIDTH  # lane 2 | lane 3
    S = np.zeros((K_steps + 1, M, 4))
    A = np.zeros((K_steps, M, 2))
    S[0, :, 0] = [v.x for v in vehicles]
    S[0, :, 2] = [v.vx for v in vehicles]
    S[0, :, 1] = [float(lane_centre(v.lane)) for v in vehicles]
    a_prev = np.zeros((M, 2))
    u_plan = torch.zeros(len(ctrl), 2 * T, dtype=torch.float64)
    u_exec = u_plan.clone()
    age = np.full(len(ctrl), commit, np.int64)  # steps of the current plan executed
    interventions = early_hits = 0
    safety = (
        None
        if safety_params is False
        else dict(SAFETY_DEFAULTS if safety_params is None else safety_params)
    )
    t_decide = np.full(n_pairs, np.nan)
    t_cross = np.full(n_pairs, np.nan)
    crossed = np.zeros(n_pairs, bool)
    collisions = 0
    idm_p = dict(IDM_DEFAULTS)
    for k in range(K_steps):
        t = k * dt
        s = S[k]
        # M's lane-change decisions (gap acceptance against the lane-2 vehicles of its pair)
        for i in mergers:
            p = pair_of[i]
            v = vehicles[i]
            if v.lane_changes or t < earliest_s - 1e-9:
                continue
            same = lane2_ix[
                (pair_of[lane2_ix] == p) & (np.abs(s[lane2_ix, 1] - y2) < 0.5 * LANE_WIDTH)
            ]
            dxs = s[same, 0] - s[i, 0]
            ok = True
            ahead, behind = same[dxs > 0], same[dxs <= 0]
            lag = 4 * p  # F's index
            if mode == "coin" and (lag in ahead) != (intent[p] == "behind"):
                continue  # the coin's side of F only
            if len(ahead):
                j = ahead[np.argmin(s[ahead, 0])]
                gap = s[j, 0] - s[i, 0] - 0.5 * (L[i] + L[j])
                ok &= gap >= _front_gap_needed(s[i, 2], s[j, 2])
            if len(behind):
                j = behind[np.argmax(s[behind, 0])]
                gap = s[i, 0] - s[j, 0] - 0.5 * (L[i] + L[j])
                ok &= gap >= _rear_gap_needed(s[i, 2], s[j, 2])
            if ok:
                v.lane_changes.append((t, float(lane_change_s), 2))
                t_decide[p] = t
        lead, gap = leaders(s[:, 0], s[:, 1], L, W)
        dv = np.where(lead >= 0, s[:, 2] - s[np.maximum(lead, 0), 2], 0.0)
        ax = np.zeros(M)
        ay = np.array([plan_lateral_actions(v, t, 1, dt, LANE_WIDTH)[0] for v in vehicles])
        ax[idm_ix] = idm_accel(s[idm_ix, 2], v0[idm_ix], gap[idm_ix], dv[idm_ix], idm_p)
        if mode == "coin":  # M makes the coin's gap: faster (ahead) or slower (behind) by coin_dv
            for i in mergers:
                p = pair_of[i]
                if vehicles[i].lane_changes:
                    continue
                if intent[p] == "ahead":
                    ax[i] = float(idm_accel(s[i, 2], v0[i] + coin_dv, gap[i], dv[i], idm_p))
                else:
                    ax[i] = -1.0 if s[i, 2] > v0[i] - coin_dv else 0.0
        for i in mergers:  # the end of the ramp, a standing obstacle while M is on it
            p = pair_of[i]
            wall = ramp_end[p] - s[i, 0] - 0.5 * L[i]
            if s[i, 1] < boundary and wall < wall_m:
                a_wall = idm_accel(s[i, 2], v0[i], max(wall, 0.1), s[i, 2], idm_p)
                ax[i] = min(ax[i], float(a_wall))
        # F replans when its plan is used up (``commit`` steps) or when it notices its M's lane
        # change (``notice_s`` after M's decision, when M's lateral speed shows in F's
        # constant-velocity prediction)
        noticed = np.isfinite(t_decide) & (np.abs(t - (t_decide + notice_s)) < 0.5 * dt)
        due = (age >= commit) | noticed[pair_of[ctrl]]
        if due.any():
            rows = np.flatnonzero(due)
            cr = ctrl[rows]
            u0 = torch.cat([u_plan[rows, 2:], u_plan[rows, -2:]], dim=1)
            lat = np.stack([plan_lateral_actions(vehicles[i], t, T, dt, LANE_WIDTH) for i in cr])
            u0[:, 1::2] = torch.as_tensor(lat)
            seen = s
            if mode != "svo":  # the controls: F sees nobody until it notices its M
                seen = s.copy()
                aware = np.isfinite(t_decide) & (t + 1e-9 >= t_decide + notice_s)
                seen[(role_of != "lag") & ~aware[pair_of], 0] = -1e9
            win = planning_windows(seen, cr, L, W, v0, a_prev, u0, T, dt, 8, ids)
            alpha = torch.as_tensor(alphas[pair_of[cr]], dtype=torch.float64)
            u_s, u_opt, _ = maxent_plan(
                reward, win, alpha, u0, newton_steps=newton_steps, noise=noise, generator=rng_t
            )
            u_plan[rows], u_exec[rows] = u_opt, u_s
            age[rows] = 0
        a_c = u_exec[torch.as_tensor(np.arange(len(ctrl))), torch.as_tensor(2 * age)].numpy().copy()
        ax[ctrl], hit = _safety_cap_each(a_c, s[ctrl, 2], gap[ctrl], dv[ctrl], safety)
        interventions += int(hit.sum())
        early_hits += int((hit & ~crossed[pair_of[ctrl]]).sum())
        age += 1
        ax = np.maximum(ax, -s[:, 2] / dt)  # no reversing
        A[k, :, 0], A[k, :, 1] = ax, ay
        nxt = s.copy()
        nxt[:, 0] = s[:, 0] + s[:, 2] * dt + 0.5 * ax * dt * dt
        nxt[:, 2] = s[:, 2] + ax * dt
        for i, v in enumerate(vehicles):
            y, vy, _ = lateral_state(v, np.array([t + dt]), LANE_WIDTH)
            nxt[i, 1], nxt[i, 3] = y[0], vy[0]
        for i in mergers:
            p = pair_of[i]
            if not crossed[p] and nxt[i, 1] >= boundary:
                crossed[p] = True
                t_cross[p] = t + dt
        ov = (np.abs(nxt[:, None, 1] - nxt[None, :, 1]) < 0.5 * (W[:, None] + W[None, :])) & (
            np.abs(nxt[:, None, 0] - nxt[None, :, 0]) < 0.5 * (L[:, None] + L[None, :])
        )
        np.fill_diagonal(ov, False)
        collisions += int(ov.sum() // 2)
        S[k + 1] = nxt
        a_prev = A[k].copy()

    tracks = tracks_output(vehicles, S, A, dt, hz, LANE_WIDTH, recording)
    tracks = assign_neighbours(tracks, lane_width=LANE_WIDTH, only_missing=False)
    tracks = finalize_tracks(
        tracks,
        source="svo_infer.sim:merge_pairs",
        fmt="sim",
        frame_rate=hz,
        dropped={},
        seed=int(seed),
        noise=float(noise),
        sim_dt=float(dt),
        horizon=T,
        safety_interventions=int(interventions),
        safety_interventions_before_crossing=int(early_hits),
        controlled=[int(ids[i]) for i in ctrl],
        reward=reward.to_dict(),
        mode=mode,
        ramp_ends={int(k): float(ramp_end[k]) for k in range(n_pairs)},
        collisions=int(collisions),
        lanes=_lane_table(recording, n_pairs, spacing, ramp_end, S),
    )
    truth = truth_table(vehicles, ctrl, tracks, dt)
    yielded = np.zeros(n_pairs, bool)
    for p in range(n_pairs):
        if np.isfinite(t_cross[p]):
            kk = int(round(t_cross[p] / dt))
            yielded[p] = S[kk, 4 * p, 0] < S[kk, 4 * p + 1, 0]
    pairs = pd.DataFrame(
        {
            "pair": np.arange(n_pairs),
            "lag_id": 10 * np.arange(n_pairs) + 1,
            "merging_id": 10 * np.arange(n_pairs) + 2,
            "leader_id": 10 * np.arange(n_pairs) + 3,
            "follower_id": 10 * np.arange(n_pairs) + 4,
            "alpha": alphas,
            "dx0": dx0,
            "dv0": dv0,
            "ramp_end": ramp_end,
            "t_decide": t_decide,
            "t_cross": t_cross,
            "yielded": yielded,
            "mode": mode,
            "intent": intent,
        }
    )
    return tracks, truth, pairs


def curved_merge_pairs(
    n_pairs: int = 12,
    seed: int = 0,
    *,
    radius: float = 5000.0,
    margin: float = 30.0,
    ramp_start: float = -40.0,
    **kwargs,
) -> dict:
    """:func:`merge_pairs` on a curved road, with lanelets (lanes 1 and 2 over the whole road,
    one on-ramp lanelet chain of lane 3 per pair, from ``ramp_start`` metres behind F's initial
    position to the ramp's end), for :func:`svo_infer.data.write_interaction` and
    :func:`svo_infer.data.write_commonroad`.

    ``radius`` [m] of the arc (:func:`svo_infer.sim.curved.curved_reference`); the road is
    gentle enough (default 5 km) that the road (``n_pairs`` × 250 m) does not come near
    itself (40 pairs: 10 km, turning by 2 rad). Returns a dict:
    ``tracks, truth, pairs`` (as :func:`merge_pairs`, straight simulator frame), ``world``
    (:func:`~svo_infer.sim.curved.to_world`), ``lanelets``, ``reference``, ``s0`` (the arc
    length of simulator ``x = 0``; loaders' ``x`` = simulator ``x + s0``).
    """
    from svo_infer.sim.curved import curved_reference, road_lanelets, to_world

    tracks, truth, pairs = merge_pairs(n_pairs, seed, **kwargs)
    half = 0.5 * tracks["length"].to_numpy()
    xmin = float((tracks["x"] - half).min())
    xmax = float((tracks["x"] + half).max())
    s0 = margin - min(xmin, ramp_start)
    total = xmax + s0 + margin
    ref = curved_reference(total, radius=radius)
    lanes = [(1, 0.0, total), (2, 0.0, total)]
    spacing = kwargs.get("spacing", 250.0)
    for p in range(n_pairs):
        lanes.append((3, s0 + p * spacing + ramp_start, s0 + float(pairs["ramp_end"].iloc[p])))
    lanelets = road_lanelets(ref, lanes)
    return {
        "tracks": tracks,
        "truth": truth,
        "pairs": pairs,
        "world": to_world(tracks, ref, s0),
        "lanelets": lanelets,
        "reference": ref,
        "s0": s0,
    }
