"""Seeded scenarios: a multi-lane highway, a merge shaped like the paper's case study, and queues
behind a slow or stop-and-go leader (:func:`queue`).

Both return ``(tracks, truth)`` from :func:`svo_infer.sim.core.simulate`.
"""

from __future__ import annotations

import math

import numpy as np

from svo_infer.model.reward import RewardModel, default_weights
from svo_infer.sim.core import Vehicle, simulate

__all__ = ["highway", "merge", "queue", "QUEUE_LEADERS", "merge_reward", "DEFAULT_ALPHAS", "MERGE_TARGET",
           "MERGE_EGO", "MERGE_REWARD_SCALE"]

DEFAULT_ALPHAS = (-math.pi / 4, 0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4)
MERGE_TARGET = 1  # the slow driver who yields, then re-accelerates
MERGE_EGO = 2  # the fast driver who merges in front of it
MERGE_REWARD_SCALE = 5.0  # the merge drivers' weights: the default weights × 5


def merge_reward():
    """The merge scenario's reward: :func:`~svo_infer.model.reward.default_weights` × 5.

    Larger weights are less noisy (more rational) MaxEnt drivers, whose windows carry enough
    evidence for a sliding-window posterior to follow an SVO switch within seconds; the
    estimator must be given the same reward (the sample ships it as ``reward.json``)."""
    return RewardModel(weights={k: MERGE_REWARD_SCALE * v for k, v in default_weights().items()})


def highway(
    n_lanes: int = 3,
    length_s: float = 40.0,
    n_vehicles: int = 30,
    alphas=DEFAULT_ALPHAS,
    n_controlled: int | None = None,
    seed: int = 0,
    *,
    hz: float = 25.0,
    noise: float = 1.0,
    lane_speeds=None,
    truck_share: float = 0.15,
    recording: str = "highway",
    desired_speed_sd: float = 1.5,
    progress_scale: tuple | None = None,
    **sim_kwargs,
):
    """A straight ``n_lanes``-lane road; MaxEnt drivers with constant α among IDM traffic.

    Vehicles are spread over the lanes (round robin, in random order), placed front to back with
    bumper gaps drawn uniformly from [30, 55] m; lane ``k``'s flow speed is ``lane_speeds[k-1]``
    (default from 32 m/s in the left lane down by 3 m/s per lane); initial speeds are the flow
    speed + N(0, 0.5²); desired speeds the flow speed + N(0, ``desired_speed_sd``²) (1.5 m/s),
    sorted fastest first from the front of each lane (so platoons spread rather than compress).
    ``truck_share`` of the
    right-lane vehicles are trucks (12 m × 2.5 m, IDM). ``n_controlled`` (default a third of
    the vehicles, at least one per α) MaxEnt drivers are chosen at random among the cars and
    take α from ``alphas`` in turn (constant over the run). No lane changes.
    Output at ``hz`` (25 Hz, HighD's rate).

    Tastes. ``progress_scale = (lo, hi)``: each MaxEnt driver (in vehicle-id order) draws a
    factor U(lo, hi) that multiplies its weight of the ``"speed"`` feature (its taste for
    progress towards its desired speed against comfort; ``Vehicle.weight_scale``), recorded in
    the truth's ``progress_scale`` column (1.0 without). The factors are drawn after every other
    draw, so a seed gives the same scene with or without them.
    """
    if not (math.isfinite(float(desired_speed_sd)) and float(desired_speed_sd) >= 0):
        raise ValueError(f"highway: desired_speed_sd must be finite and ≥ 0, found {desired_speed_sd!r}")
    if progress_scale is not None:
        if len(progress_scale) != 2:
            raise ValueError(f"highway: progress_scale must be (lo, hi), found {progress_scale!r}")
        lo, hi = (float(v) for v in progress_scale)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"highway: progress_scale must be (lo, hi) with 0 < lo ≤ hi, found {progress_scale!r}")
    rng = np.random.default_rng(seed)
    if lane_speeds is None:
        lane_speeds = [32.0 - 3.0 * k for k in range(n_lanes)]
    if len(lane_speeds) != n_lanes:
        raise ValueError(f"highway: lane_speeds needs {n_lanes} entries")
    lanes = np.resize(np.arange(1, n_lanes + 1), n_vehicles)
    rng.shuffle(lanes)
    alphas = [float(a) for a in alphas]
    if n_controlled is None:
        n_controlled = min(n_vehicles, max(len(alphas), n_vehicles // 3))
    specs = []
    vid = 1
    for lane in range(1, n_lanes + 1):
        n = int((lanes == lane).sum())
        x = 0.0
        # desired speeds sorted fastest first (front to back): platoons spread out slowly
        # instead of every faster driver pressing on the slowest one
        v_des = np.sort(lane_speeds[lane - 1] + float(desired_speed_sd) * rng.standard_normal(n))[::-1]
        for m in range(n):
            truck = lane == n_lanes and rng.random() < truck_share
            Lv, Wv = (12.0, 2.5) if truck else (float(rng.uniform(4.2, 5.0)), 1.8)
            v_flow = lane_speeds[lane - 1]
            specs.append(
                dict(
                    vehicle_id=vid,
                    x=x - 0.5 * Lv,
                    vx=v_flow + 0.5 * rng.standard_normal(),
                    lane=lane,
                    desired_speed=float(v_des[m]) - (3.0 if truck else 0.0),
                    length=Lv,
                    width=Wv,
                    truck=truck,
                )
            )
            x -= Lv + rng.uniform(30.0, 55.0)
            vid += 1
    cars = [i for i, s in enumerate(specs) if not s["truck"]]
    chosen = rng.choice(cars, size=min(n_controlled, len(cars)), replace=False)
    vehicles = []
    for i, s in enumerate(specs):
        s = dict(s)
        s.pop("truck")
        if i in set(chosen.tolist()):
            j = int(np.flatnonzero(chosen == i)[0])
            s.update(controller="maxent", alpha=alphas[j % len(alphas)])
        vehicles.append(Vehicle(**s))
    if progress_scale is not None:  # after every other draw: the scene of a seed is unchanged
        for v in vehicles:
            if v.controller == "maxent":
                v.weight_scale = {"speed": float(rng.uniform(lo, hi))}
    return simulate(
        vehicles,
        length_s,
        hz=hz,
        seed=seed,
        noise=noise,
        recording=recording,
        name="highway",
        **sim_kwargs,
    )


def merge(
    seed: int = 0,
    *,
    duration: float = 16.0,
    hz: float = 10.0,
    noise: float = 1.0,
    reward=None,
    commit: int = 14,
    safety_params=False,
    target_alpha=((0.0, 3 * math.pi / 4), (6.0, math.pi / 8)),
    ego_alpha=((0.0, 0.0), (4.0, math.pi / 4)),
    lane_change=(2.2, 4.0),
    ego_x0: float = -18.0,
    ego_speed: float = 16.0,
    target_desired: float = 14.0,
    ego_desired: float = 9.0,
    leader=(70.0, 12.0, 16.0),
    recording: str = "merge",
    **sim_kwargs,
):
    """A merge shaped like the paper's case study (NGSIM I-80, vehicles 46/45).

    Lane 2: the target (id :data:`MERGE_TARGET` = 1, 7 m/s, desired ``target_desired`` = 14
    m/s) between an IDM leader 70 m ahead (id 3, 12 m/s, desired 16 m/s: ``leader = (x0, vx,
    desired)``) and an IDM follower (id 4). The ego (id :data:`MERGE_EGO` = 2, 16 m/s, desired
    ``ego_desired`` = 9 m/s) comes up from behind in lane 3 (the merging lane) and moves into
    lane 2 in front of the target by a minimum-jerk lane change (``lane_change = (t_start,
    duration)`` [s], default 2.2 s and 4 s). Lane 1 carries two IDM vehicles (ids 5, 6).

    SVO (piecewise constant, known): the target yields with α = 3π/4 until t = 6 s, then
    re-accelerates with α = π/8; the ego is individualistic (α = 0) until t = 4 s, then
    prosocial (α = π/4). Both are MaxEnt drivers; the others IDM. Output at ``hz`` (10 Hz).

    Drivers the window-level estimator can be checked on (the defaults): ``reward`` =
    :func:`merge_reward` (default weights × 5), ``commit = 14`` (each sampled plan is executed
    for a whole 14-step window before replanning) and no safety layer (``safety_params=False``;
    the geometry keeps every gap above 10 m for seeds 0–5). ``commit=1`` gives receding-horizon
    drivers and ``safety_params=None`` the IDM safety layer; both are misspecified for the
    window likelihood (docs/model.md, "Recovery on the simulator").
    """
    t0, dur = lane_change
    vehicles = [
        Vehicle(
            MERGE_TARGET,
            x=0.0,
            vx=7.0,
            lane=2,
            desired_speed=target_desired,
            controller="maxent",
            alpha=[tuple(p) for p in target_alpha],
        ),
        Vehicle(
            MERGE_EGO,
            x=ego_x0,
            vx=float(ego_speed),
            lane=3,
            desired_speed=ego_desired,
            controller="maxent",
            alpha=[tuple(p) for p in ego_alpha],
            lane_changes=[(t0, dur, 2)],
        ),
        Vehicle(3, x=float(leader[0]), vx=float(leader[1]), lane=2, desired_speed=float(leader[2])),
        Vehicle(4, x=-24.0, vx=7.0, lane=2, desired_speed=9.0),
        Vehicle(5, x=20.0, vx=10.0, lane=1, desired_speed=11.0),
        Vehicle(6, x=-12.0, vx=10.0, lane=1, desired_speed=11.0, length=12.0, width=2.5),
    ]
    return simulate(
        vehicles,
        duration,
        hz=hz,
        seed=seed,
        noise=noise,
        recording=recording,
        name="merge",
        reward=merge_reward() if reward is None else reward,
        commit=commit,
        safety_params=safety_params,
        **sim_kwargs,
    )


QUEUE_LEADERS = ("slow", "stop-and-go")


def queue(
    n_drivers: int = 8,
    seed: int = 0,
    *,
    leader: str = "stop-and-go",
    alpha: float = 0.0,
    duration: float = 24.0,
    hz: float = 5.0,
    speed: float = 14.0,
    desired_speed: float = 30.0,
    low: float = 4.0,
    period: float = 8.0,
    gap: float = 25.0,
    follower: bool = True,
    **sim_kwargs,
):
    """Drivers in a queue behind a leader they cannot pass (the caution cases of docs/model.md).

    ``n_drivers`` groups, 800 m apart on lane 2: a MaxEnt driver (ids 1, 4, 7, …; SVO ``alpha``
    [rad], desired speed ``desired_speed`` [m/s], starting at ``speed``) ``gap`` m behind its
    leader (ids 2, 5, …) and, with ``follower``, an IDM follower ``gap`` m behind it (ids 3, 6,
    …; desired speed ``desired_speed``). The leader is:

    * ``"slow"``: an IDM car at constant desired speed ``speed`` (the driver wants to go faster);
    * ``"stop-and-go"``: a scripted car whose target speed alternates between ``speed`` and
      ``low`` every ``period``/2 s (it brakes at up to 3 m/s² and accelerates at up to
      1.5 m/s²), the group's phase shifted by ``period``·j/``n_drivers``.

    Receding-horizon drivers (``commit=1``) with the safety layer on (the simulator's defaults;
    ``sim_kwargs`` go to :func:`~svo_infer.sim.simulate`). An individualistic driver (α = 0)
    here keeps its distance for its own sake: its braking is caution, not prosociality.
    """
    if leader not in QUEUE_LEADERS:
        raise ValueError(f"queue: leader must be one of {QUEUE_LEADERS}, found {leader!r}")
    if n_drivers < 1:
        raise ValueError(f"queue: n_drivers must be ≥ 1, found {n_drivers!r}")
    vehicles = []
    for j in range(int(n_drivers)):
        x0 = 800.0 * j
        vid = 3 * j + 1
        vehicles.append(Vehicle(vid, x=x0, vx=speed, lane=2, desired_speed=desired_speed,
                                controller="maxent", alpha=float(alpha)))
        if leader == "slow":
            vehicles.append(Vehicle(vid + 1, x=x0 + gap, vx=speed, lane=2, desired_speed=speed))
        else:
            shift = period * j / n_drivers
            prof = [(0.0, speed)]
            t = period / 2 - shift % (period / 2)
            on_low = True
            while t < duration:
                prof.append((t, low if on_low else speed))
                on_low = not on_low
                t += period / 2
            vehicles.append(Vehicle(vid + 1, x=x0 + gap, vx=speed, lane=2, desired_speed=speed,
                                    controller="scripted", speed_profile=prof))
        if follower:
            vehicles.append(Vehicle(vid + 2, x=x0 - gap, vx=speed, lane=2, desired_speed=desired_speed))
    return simulate(vehicles, duration, hz=hz, seed=seed, name=f"queue-{leader}", **sim_kwargs)
