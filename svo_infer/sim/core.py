"""The traffic simulator: MaxEnt drivers with known SVO among IDM background traffic.

Road frame as in :mod:`svo_infer.data.schema`: ``x`` along the road, ``y`` positive to the
LEFT; lane ``k`` (1 = leftmost, NGSIM convention) has its centre at
``y = −(k − ½)·lane_width`` (lane width 3.7 m).

Time. Every vehicle is a double integrator (:mod:`svo_infer.data.dynamics`) with piecewise-constant
accelerations over the simulation step ``dt = 0.2 s`` (the estimator's 5 Hz). Output at
``hz`` (10 Hz for NGSIM, 25 Hz for HighD) is the exact continuous motion between the knots:
``x(t_k + τ) = x_k + vx_k τ + ½ ax_k τ²`` (``vx`` linear, ``ax`` constant within a step);
the lateral motion is the prescribed path itself (``y, vy, ay`` analytic), so nothing is
interpolated.

Lateral paths. A vehicle keeps its lane unless it has lane changes ``(t_start, duration,
to_lane)``: a minimum-jerk (quintic) move ``y = y_a + (y_b − y_a)(10s³ − 15s⁴ + 6s⁵)``,
``s = (t − t_start)/duration`` — zero lateral speed and acceleration at both ends. The
MaxEnt planner takes the path's lateral actions over its horizon as given and plans the
longitudinal ones (see :mod:`svo_infer.sim.planner`). ``lane_id`` is the lane holding the
vehicle's centre.

Controllers.
* ``"maxent"``: receding-horizon MaxEnt planning with ``R_α`` (α(t) known, constant or
  piecewise constant), batched over all such drivers at each step, then the safety layer of
  :mod:`svo_infer.sim.idm` (counted in ``attrs["safety_interventions"]``; a competitive or
  individualistic driver has no reward for keeping clear of its leader — ``proximity`` is in
  ``R_g`` — so the layer is what keeps it from colliding).
* ``"idm"``: :func:`svo_infer.sim.idm.idm_accel` with :data:`~svo_infer.sim.idm.IDM_DEFAULTS`.

Speeds never go negative (the acceleration of a step is raised so that ``vx ≥ 0``).

Neighbours seen by a planner: up to ``max_neighbours`` (8) other vehicles within 80 m
longitudinally and 6 m laterally, nearest first, each predicted at constant velocity from
its current state over the horizon.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch

from svo_infer.data.dynamics import DT
from svo_infer.data.neighbours import assign_neighbours
from svo_infer.data.schema import finalize_tracks
from svo_infer.model.reward import RewardModel
from svo_infer.sim.idm import IDM_DEFAULTS, SAFETY_DEFAULTS, idm_accel, leaders
from svo_infer.sim.planner import maxent_plan, plan_windows

__all__ = [
    "LANE_WIDTH",
    "HORIZON",
    "Vehicle",
    "lane_centre",
    "alpha_at",
    "simulate",
    "min_gap",
    # building blocks of simulate, shared with other scenario runners (sim.merges)
    "lateral_state",
    "plan_lateral_actions",
    "planning_windows",
    "tracks_output",
    "truth_table",
    "driver_weight_scale",
]

LANE_WIDTH = 3.7  # [m]
HORIZON = 14  # planned actions (the estimator's window: H = 15 frames)
_RANGE_X, _RANGE_Y = 80.0, 6.0  # [m] neighbour range of a planner


SCRIPT_TAU = 1.0  # [s] time constant of a scripted vehicle's speed tracking
SCRIPT_ACCEL, SCRIPT_BRAKE = 1.5, 3.0  # [m/s²] its acceleration and braking limits


def scripted_accel(v: Vehicle, t: float, speed: float) -> float:
    """A scripted vehicle's acceleration [m/s²] at time t [s] and speed [m/s]."""
    target = float(alpha_at(v.speed_profile, np.array([t]))[0])
    return float(np.clip((target - speed) / SCRIPT_TAU, -SCRIPT_BRAKE, SCRIPT_ACCEL))


def lane_centre(lane, lane_width: float = LANE_WIDTH):
    """Lateral position [m] of the centre of lane ``lane`` (1 = leftmost; y positive left)."""
    return -(np.asarray(lane, dtype=np.float64) - 0.5) * lane_width


@dataclass
class Vehicle:
    """One simulated vehicle.

    vehicle_id : id written to the files.
    x, vx : initial longitudinal position of the centre [m] and speed [m/s].
    lane : initial lane (1 = leftmost).
    desired_speed : [m/s] (IDM's v0; the MaxEnt speed-tracking target).
    controller : ``"maxent"``, ``"idm"`` or ``"scripted"`` (follows ``speed_profile``).
    alpha : SVO [rad] of a MaxEnt driver: a float, or a list of ``(t_start, alpha)`` pairs
        (piecewise constant; the first pair should start at 0).
    speed_profile : a ``"scripted"`` vehicle's target speed [m/s], a list of ``(t_start [s],
        v [m/s])`` pairs (piecewise constant), tracked with time constant
        :data:`SCRIPT_TAU` and accelerations within [−:data:`SCRIPT_BRAKE`, :data:`SCRIPT_ACCEL`]
        (a leader that brakes and accelerates: stop-and-go).
    lane_changes : list of ``(t_start [s], duration [s], to_lane)``.
    length, width : [m].
    weight_scale : a MaxEnt driver's own tastes: per-feature multipliers (≥ 0) of its reward
        weights by feature name, e.g. ``{"speed": 1.6}`` (a driver who cares 1.6× as much as the
        reward's default for progress towards its desired speed); names are checked against the
        reward's features by :func:`simulate`. None: the reward's weights as they are.
    """

    vehicle_id: int
    x: float
    vx: float
    lane: int
    desired_speed: float
    controller: str = "idm"
    alpha: float | list = 0.0
    lane_changes: list = field(default_factory=list)
    length: float = 4.5
    width: float = 1.8
    speed_profile: list | None = None
    weight_scale: dict | None = None

    def __post_init__(self):
        if self.controller not in ("maxent", "idm", "scripted"):
            raise ValueError(f"Vehicle {self.vehicle_id}: controller must be 'maxent', 'idm' or 'scripted', "
                             f"found {self.controller!r}")
        if (self.controller == "scripted") != (self.speed_profile is not None):
            raise ValueError(f"Vehicle {self.vehicle_id}: a speed_profile is given exactly for a 'scripted' "
                             f"controller (found controller={self.controller!r}, speed_profile="
                             f"{self.speed_profile!r})")
        if self.weight_scale is not None:
            if self.controller != "maxent":
                raise ValueError(f"Vehicle {self.vehicle_id}: weight_scale is for a 'maxent' driver "
                                 f"(found controller={self.controller!r})")
            bad = {k: v for k, v in self.weight_scale.items() if not (math.isfinite(float(v)) and float(v) >= 0)}
            if bad:
                raise ValueError(f"Vehicle {self.vehicle_id}: weight_scale values must be finite and ≥ 0, "
                                 f"found {bad}")


def alpha_at(alpha, t):
    """α(t) of a schedule (float or list of ``(t_start, alpha)``) at times ``t``."""
    t = np.asarray(t, dtype=np.float64)
    if np.isscalar(alpha) or np.ndim(alpha) == 0:
        return np.full(t.shape, float(alpha))
    sched = sorted((float(a), float(b)) for a, b in alpha)
    starts = np.array([s for s, _ in sched])
    vals = np.array([v for _, v in sched])
    k = np.searchsorted(starts, t + 1e-9, side="right") - 1
    return vals[np.clip(k, 0, len(vals) - 1)]


def lateral_state(v: Vehicle, t, lane_width):
    """Prescribed y, vy, ay at times t (arrays)."""
    t = np.asarray(t, dtype=np.float64)
    y = np.full(t.shape, float(lane_centre(v.lane, lane_width)))
    vy = np.zeros(t.shape)
    ay = np.zeros(t.shape)
    cur = v.lane
    for t0, dur, to_lane in sorted(v.lane_changes):
        dy = float(lane_centre(to_lane, lane_width) - lane_centre(cur, lane_width))
        s = np.clip((t - t0) / dur, 0.0, 1.0)
        inside = (t > t0) & (t < t0 + dur)
        y = y + dy * (10 * s**3 - 15 * s**4 + 6 * s**5)
        vy = vy + np.where(inside, dy * (30 * s**2 - 60 * s**3 + 30 * s**4) / dur, 0.0)
        ay = ay + np.where(inside, dy * (60 * s - 180 * s**2 + 120 * s**3) / dur**2, 0.0)
        cur = to_lane
    return y, vy, ay


def plan_lateral_actions(v: Vehicle, t0, T, dt, lane_width):
    """Piecewise-constant lateral actions over the horizon that carry the path's vy between
    knots: ``ay_k = (vy(t0 + (k+1) dt) − vy(t0 + k dt)) / dt``."""
    _, vy, _ = lateral_state(v, t0 + dt * np.arange(T + 1), lane_width)
    return np.diff(vy) / dt


def simulate(
    vehicles: list[Vehicle],
    duration: float,
    *,
    hz: float = 10.0,
    seed: int = 0,
    noise: float = 1.0,
    reward: RewardModel | None = None,
    dt: float = DT,
    horizon: int = HORIZON,
    newton_steps: int = 3,
    commit: int = 1,
    max_neighbours: int = 8,
    lane_width: float = LANE_WIDTH,
    recording: str = "sim",
    idm_params: dict | None = None,
    safety_params: dict | bool | None = None,
    name: str = "simulate",
):
    """Simulate ``duration`` seconds; returns ``(tracks, truth)``.

    ``commit`` is the number of steps of each sampled MaxEnt plan that are executed before the
    driver replans (1 = receding horizon, the default; ``horizon`` = open-loop segments whose
    actions are exact draws of the window-level MaxEnt law when windows align with them).
    ``safety_params``: None — the safety layer with :data:`~svo_infer.sim.idm.SAFETY_DEFAULTS`;
    a dict — with those IDM parameters; ``False`` — no safety layer (plans are executed as
    drawn; then check :func:`~svo_infer.sim.min_gap` for collisions).

    tracks : canonical track table at ``hz`` (see :mod:`svo_infer.data.schema`), frames
        ``round(t · hz)`` from 0, neighbour ids by
        :func:`svo_infer.data.neighbours.assign_neighbours`; ``attrs``: ``source``
        (``"svo_infer.sim:<name>"``), ``format`` = ``"sim"``, ``frame_rate``, ``dropped`` ({}),
        ``seed``, ``noise``, ``sim_dt``, ``horizon``, ``safety_interventions`` (vehicle-steps
        where the safety layer lowered a planned acceleration), ``hessians_floored``,
        ``controlled`` (ids of the MaxEnt drivers) and ``reward`` (the reward model as a dict).
    truth : ``DataFrame(vehicle_id, t, frame, alpha, alpha_deg, alpha_plan, desired_speed,
        progress_scale)``,
        one row per MaxEnt driver per output frame; ``alpha`` is the driver's SVO at ``t`` (its
        preference), ``alpha_plan`` the angle the action in force at ``t`` was planned with
        (they differ for ``commit > 1``: a plan drawn before a switch runs to its end, so the
        behaviour changes at the first replanning after the switch); ``progress_scale`` the
        driver's ``weight_scale["speed"]`` (1.0 without one). Join it to estimates on
        ``(vehicle_id, t)``.

    A driver's ``weight_scale`` multiplies its weights of ``R_α``
    (:meth:`~svo_infer.model.reward.RewardModel.angle_weights`) feature by feature; an unknown
    feature name raises ValueError naming the vehicle.
    """
    reward = reward or RewardModel()
    rng_t = torch.Generator().manual_seed(int(seed))
    if not 1 <= int(commit) <= horizon:
        raise ValueError(f"commit must be in [1, horizon={horizon}], found {commit}")
    commit = int(commit)
    ids = np.array([v.vehicle_id for v in vehicles], np.int64)
    if len(set(ids.tolist())) != len(ids):
        raise ValueError(f"{name}: duplicate vehicle ids")
    M = len(vehicles)
    K_steps = int(round(duration / dt))
    T = int(horizon)
    L = np.array([v.length for v in vehicles])
    W = np.array([v.width for v in vehicles])
    v0 = np.array([v.desired_speed for v in vehicles])
    ctrl = np.flatnonzero([v.controller == "maxent" for v in vehicles])
    idm_ix = np.flatnonzero([v.controller == "idm" for v in vehicles])
    script_ix = np.flatnonzero([v.controller == "scripted" for v in vehicles])
    w_scale = driver_weight_scale(vehicles, ctrl, reward, name)
    S = np.zeros((K_steps + 1, M, 4))  # knots: x, y, vx, vy
    A = np.zeros((K_steps, M, 2))
    S[0, :, 0] = [v.x for v in vehicles]
    S[0, :, 2] = [v.vx for v in vehicles]
    for i, v in enumerate(vehicles):
        y, vy, _ = lateral_state(v, np.array([0.0]), lane_width)
        S[0, i, 1], S[0, i, 3] = y[0], vy[0]
    a_prev = np.zeros((M, 2))
    u_plan = torch.zeros(len(ctrl), 2 * T, dtype=torch.float64)
    u_exec = u_plan  # the sampled plan being executed (set at every replanning step)
    interventions = floored = 0
    if safety_params is False:
        safety = None  # no safety layer: MaxEnt drivers execute their plans as drawn
    else:
        safety = dict(SAFETY_DEFAULTS if safety_params is None else safety_params)
    idm_p = dict(IDM_DEFAULTS if idm_params is None else idm_params)
    for k in range(K_steps):
        t = k * dt
        s = S[k]
        lead, gap = leaders(s[:, 0], s[:, 1], L, W)
        dv = np.where(lead >= 0, s[:, 2] - s[np.maximum(lead, 0), 2], 0.0)
        ax = np.zeros(M)
        ay = np.zeros(M)
        for i, v in enumerate(vehicles):
            ay[i] = plan_lateral_actions(v, t, 1, dt, lane_width)[0]
        if len(idm_ix):
            ax[idm_ix] = idm_accel(s[idm_ix, 2], v0[idm_ix], gap[idm_ix], dv[idm_ix], idm_p)
        for i in script_ix:
            ax[i] = scripted_accel(vehicles[i], t, s[i, 2])
        if len(ctrl) and k % commit:  # keep executing the committed sample of the last plan
            a_c = u_exec[:, 2 * (k % commit)].numpy().copy()
            ax[ctrl], hits = safety_cap(a_c, s[ctrl, 2], gap[ctrl], dv[ctrl], safety)
            interventions += int(hits.sum())
        elif len(ctrl):
            # warm start: the previous plan shifted by one step; lateral actions prescribed
            u0 = torch.cat([u_plan[:, 2:], u_plan[:, -2:]], dim=1)
            lat = np.stack([plan_lateral_actions(vehicles[i], t, T, dt, lane_width) for i in ctrl])
            u0[:, 1::2] = torch.as_tensor(lat)
            win = planning_windows(s, ctrl, L, W, v0, a_prev, u0, T, dt, max_neighbours, ids)
            alpha = torch.as_tensor(
                np.array([alpha_at(vehicles[i].alpha, t) for i in ctrl]), dtype=torch.float64
            )
            u_s, u_opt, info = maxent_plan(
                reward, win, alpha, u0, newton_steps=newton_steps, noise=noise, generator=rng_t,
                weight_scale=w_scale,
            )
            floored += info["floored"]
            u_plan = u_opt
            u_exec = u_s
            a_c = u_s[:, 0].numpy().copy()
            ax[ctrl], hits = safety_cap(a_c, s[ctrl, 2], gap[ctrl], dv[ctrl], safety)
            interventions += int(hits.sum())
        ax = np.maximum(ax, -s[:, 2] / dt)  # no reversing
        A[k, :, 0], A[k, :, 1] = ax, ay
        nxt = step_state(s, ax, vehicles, t, dt, lane_width)
        S[k + 1] = nxt
        a_prev = A[k].copy()

    tracks = tracks_output(vehicles, S, A, dt, hz, lane_width, recording)
    tracks = assign_neighbours(tracks, lane_width=lane_width, only_missing=False)
    tracks = finalize_tracks(
        tracks,
        source=f"svo_infer.sim:{name}",
        fmt="sim",
        frame_rate=hz,
        dropped={},
        seed=int(seed),
        noise=float(noise),
        sim_dt=float(dt),
        horizon=T,
        safety_interventions=int(interventions),
        hessians_floored=int(floored),
        controlled=[int(ids[i]) for i in ctrl],
        reward=reward.to_dict(),
    )
    truth = truth_table(vehicles, ctrl, tracks, dt, commit)
    return tracks, truth


def driver_weight_scale(vehicles, ctrl, reward: RewardModel, name: str = "simulate"):
    """The (n, F) multipliers of the controlled drivers ``ctrl``' reward weights (features in
    ``reward.feature_names`` order) from their ``weight_scale``; None when no driver has one.
    An unknown feature name raises ValueError naming the vehicle."""
    if not any(vehicles[i].weight_scale for i in ctrl):
        return None
    names = list(reward.feature_names)
    out = torch.ones(len(ctrl), len(names), dtype=torch.float64)
    for r, i in enumerate(ctrl):
        ws = vehicles[i].weight_scale or {}
        unknown = sorted(set(ws) - set(names))
        if unknown:
            raise ValueError(f"{name}: vehicle {vehicles[i].vehicle_id}: weight_scale has unknown "
                             f"features {unknown}; the reward's features are {names}")
        for k, val in ws.items():
            out[r, names.index(k)] = float(val)
    return out


def safety_cap(a_planned, v, gap, dv, safety):
    """The safety layer (:mod:`svo_infer.sim.idm`): planned accelerations [m/s²] above its IDM
    bound are lowered to it; returns ``(a, hit)`` with ``hit`` the (n,) mask of capped drivers."""
    if safety is None:
        return a_planned, np.zeros(len(a_planned), bool)
    a_safe = idm_accel(v, np.inf, gap, dv, safety, free_term=False)
    hit = a_planned > a_safe + 1e-9
    return np.where(hit, a_safe, a_planned), hit


def step_state(s, ax, vehicles, t, dt, lane_width):
    """One simulator step: states ``s`` (M, 4) ``(x, y, vx, vy)`` at time ``t`` [s] → ``t + dt``,
    longitudinally the double integrator under ``ax`` (M,) [m/s²], laterally each vehicle's
    prescribed path (:func:`lateral_state`)."""
    nxt = s.copy()
    nxt[:, 0] = s[:, 0] + s[:, 2] * dt + 0.5 * ax * dt * dt
    nxt[:, 2] = s[:, 2] + ax * dt
    for i, v in enumerate(vehicles):
        y, vy, _ = lateral_state(v, np.array([t + dt]), lane_width)
        nxt[i, 1], nxt[i, 3] = y[0], vy[0]
    return nxt


def planning_windows(s, ctrl, L, W, v0, a_prev, u0, T, dt, K, ids):
    """Planning windows of the controlled drivers with constant-velocity neighbour predictions."""
    n = len(ctrl)
    dx = s[None, :, 0] - s[ctrl, None, 0]  # (n, M)
    dy = s[None, :, 1] - s[ctrl, None, 1]
    dist = np.hypot(dx, dy)
    ok = (np.abs(dx) < _RANGE_X) & (np.abs(dy) < _RANGE_Y)
    ok[np.arange(n), ctrl] = False
    dist = np.where(ok, dist, np.inf)
    order = np.argsort(dist, axis=1, kind="stable")[:, :K]
    K_eff = order.shape[1]
    valid = np.take_along_axis(ok, order, axis=1)  # (n, K)
    steps = dt * np.arange(T + 1)
    pred = np.empty((len(s), T + 1, 4))
    pred[:, :, 0] = s[:, None, 0] + s[:, None, 2] * steps
    pred[:, :, 1] = s[:, None, 1] + s[:, None, 3] * steps
    pred[:, :, 2] = s[:, None, 2]
    pred[:, :, 3] = s[:, None, 3]
    nb = pred[order] * valid[:, :, None, None]
    mask = np.repeat(valid[:, :, None], T + 1, axis=2)
    size = np.stack([L[order], W[order]], -1) * valid[:, :, None]
    tt = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)  # noqa: E731
    if K_eff == 0:
        nb, mask, size = (
            np.zeros((n, 0, T + 1, 4)),
            np.zeros((n, 0, T + 1), bool),
            np.zeros((n, 0, 2)),
        )
    return plan_windows(
        tt(s[ctrl]),
        tt(a_prev[ctrl]),
        u0,
        tt(nb),
        torch.as_tensor(mask),
        tt(size),
        tt(np.stack([L[ctrl], W[ctrl]], -1)),
        tt(v0[ctrl]),
        dt=dt,
        vehicle_id=ids[ctrl],
    )


def tracks_output(vehicles, S, A, dt, hz, lane_width, recording):
    """The canonical track table of a simulation: states S and actions A per step, resampled to
    ``hz`` [Hz], lanes and neighbours assigned."""
    K = A.shape[0]
    n_out = int(math.floor(K * dt * hz + 1e-9)) + 1
    frames = np.arange(n_out)
    t = frames / hz
    k = np.minimum(np.floor(t / dt + 1e-9).astype(int), K - 1)
    tau = t - k * dt
    rows = []
    for i, v in enumerate(vehicles):
        x = S[k, i, 0] + S[k, i, 2] * tau + 0.5 * A[k, i, 0] * tau**2
        vx = S[k, i, 2] + A[k, i, 0] * tau
        ax = A[k, i, 0]
        y, vy, ay = lateral_state(v, t, lane_width)
        lane = 1 + np.floor(-y / lane_width).astype(np.int64)
        rows.append(
            pd.DataFrame(
                {
                    "recording": recording,
                    "vehicle_id": v.vehicle_id,
                    "frame": frames,
                    "t": t,
                    "x": x,
                    "y": y,
                    "vx": vx,
                    "vy": vy,
                    "ax": ax,
                    "ay": ay,
                    "speed": np.hypot(vx, vy),
                    "length": v.length,
                    "width": v.width,
                    "lane_id": lane,
                }
            )
        )
    return pd.concat(rows, ignore_index=True)


def truth_table(vehicles, ctrl, tracks, dt, commit: int = 1):
    """The true α of the controlled drivers ``ctrl`` at every output frame of ``tracks``:
    ``alpha`` (the preference at the frame's simulation step) and ``alpha_plan`` (the α at the
    step where the plan in force was drawn: steps that are multiples of ``commit``)."""
    out = []
    for i in ctrl:
        v = vehicles[i]
        sub = tracks[tracks["vehicle_id"] == v.vehicle_id]
        t = sub["t"].to_numpy()
        k = np.floor(t / dt + 1e-9)
        a = alpha_at(v.alpha, k * dt)
        a_plan = alpha_at(v.alpha, np.floor(k / commit) * commit * dt)
        out.append(
            pd.DataFrame(
                {
                    "vehicle_id": v.vehicle_id,
                    "t": t,
                    "frame": sub["frame"].to_numpy(),
                    "alpha": a,
                    "alpha_deg": np.degrees(a),
                    "alpha_plan": a_plan,
                    "desired_speed": v.desired_speed,
                    "progress_scale": float((v.weight_scale or {}).get("speed", 1.0)),
                }
            )
        )
    if not out:
        return pd.DataFrame(
            columns=["vehicle_id", "t", "frame", "alpha", "alpha_deg", "alpha_plan", "desired_speed",
                     "progress_scale"]
        )
    return pd.concat(out, ignore_index=True)


def min_gap(tracks: pd.DataFrame, lateral_margin: float = 0.0):
    """Smallest bumper-to-bumper gap [m] between laterally overlapping vehicles over a table.

    Two vehicles overlap laterally when ``|Δy| < (W_a + W_b)/2 + lateral_margin``; the gap is
    ``|Δx| − (L_a + L_b)/2`` (negative = collision). Returns ``(gap, frame, id_a, id_b)``;
    ``(inf, -1, 0, 0)`` when no pair ever overlaps laterally.
    """
    best = (np.inf, -1, 0, 0)
    for (_, fr), g in tracks.groupby(["recording", "frame"], sort=False):
        x, y = g["x"].to_numpy(), g["y"].to_numpy()
        Ln, Wd = g["length"].to_numpy(), g["width"].to_numpy()
        ov = np.abs(y[:, None] - y[None, :]) < 0.5 * (Wd[:, None] + Wd[None, :]) + lateral_margin
        gp = np.abs(x[:, None] - x[None, :]) - 0.5 * (Ln[:, None] + Ln[None, :])
        np.fill_diagonal(ov, False)
        gp = np.where(ov, gp, np.inf)
        if np.isfinite(gp).any():
            a, b = np.unravel_index(np.argmin(gp), gp.shape)
            if gp[a, b] < best[0]:
                vid = g["vehicle_id"].to_numpy()
                best = (float(gp[a, b]), int(fr), int(vid[a]), int(vid[b]))
    return best
