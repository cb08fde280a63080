"""Simulated prediction clips with the target's true SVO and its SVO posterior draws.

A data set for trajectory predictors that consume SVO posteriors (the ``diffusion``
package is one): :func:`prediction_dataset` designs the merge scenes, simulates them,
cuts prediction clips and estimates each clip's SVO posterior with :func:`svo_infer.estimate`.

Scene (one per ``scene``; all scenes are simulated in ONE :func:`svo_infer.sim.simulate` call,
1 km apart on the same road, so the MaxEnt planning is batched over every target):

* the **target** (id ``3s + 1``): a MaxEnt driver in lane 2 at ``v0 ~ U(speed)`` = its
  desired speed, with a constant SVO α drawn from ``alphas`` (default {0, π/4, π/2, 3π/4},
  balanced over the scenes);
* the **merger** (id ``3s + 2``, the clip's ego): an IDM vehicle in lane 3 (the right lane),
  faster by ``closing`` m/s, that starts behind the target so that it draws level at
  ``t_pass ~ U(2.6, 3.6)`` s — around the prediction origin (2.8 s) — and, with
  probability ``merge_prob``, moves into lane 2 in front of the target (minimum-jerk lane
  change of 3 s starting ``U(0.3, 1.0)`` s after t_pass). Its observed future is the plan;
* a background IDM car in lane 1 (id ``3s + 3``) with probability 0.5 (a neighbour in the
  clip; out of the planner's lateral range).

Why it tests SVO: the target's history (t ≤ 2.8 s) is steady cruising — the merger is still
out of the proximity range — so it carries little about α; in the future a prosocial target
(α ≥ π/4) drops back to open a gap to the merger alongside/ahead of it, the more so the
larger α, while an individualistic one (α = 0) keeps its speed. With the simulator's default
reward weights the yielding is weak (a few tenths of a m/s) and the safety layer dominates,
so the scenes use a reward with a stronger proximity term and a smaller effort term
(:data:`PREDICTION_REWARD`: ``proximity`` 30, ``effort`` 2), and the SVO posterior is computed
with the same reward. Measured (96 scenes, noise 1): the future deviation from constant
velocity at +5 s is about −0.5, −3, −5 and −6 m for α = 0, π/4, π/2, 3π/4, with the history
speed change ≲ 0.3 m/s for every α.

Pipeline: simulate at 10 Hz → a recording per scene (neighbours recomputed with
:func:`svo_infer.data.assign_neighbours`) → :func:`svo_infer.data.resample` to 5 Hz →
:func:`svo_infer.data.clips` (history 15, future 25), keeping the targets' clips whose ego is
their merger → the true α from the truth table at each clip's last history frame → the SVO
posterior of the target's window of 15 frames ending at the prediction origin
(:func:`svo_infer.data.windows`, :func:`svo_infer.estimate` with the exact
:class:`~svo_infer.Grid` sampler), as (N, S) draws.

>>> from svo_infer.sim import prediction_dataset                        # doctest: +SKIP
>>> data = prediction_dataset(40, seed=0)                               # doctest: +SKIP
>>> data.clips.target_future.shape, data.draws.shape                    # doctest: +SKIP
((40, 25, 2), (40, 100))
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from svo_infer.data import assign_neighbours, clips, resample, windows
from svo_infer.data.containers import Clips
from svo_infer.infer import Grid, estimate
from svo_infer.model.reward import RewardModel
from svo_infer.sim.core import Vehicle, simulate

__all__ = [
    "PredictionData",
    "prediction_dataset",
    "prediction_scenes",
    "PREDICTION_ALPHAS",
    "PREDICTION_REWARD",
]

PREDICTION_ALPHAS = (0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4)  # [rad]
PREDICTION_REWARD = {"proximity": 30.0, "effort": 2.0}  # weights overriding the defaults
SCENE_SPACING = 1000.0  # [m] between scenes on the one simulated road


@dataclass
class PredictionData:
    """What :func:`prediction_dataset` returns: N clips, their true α and SVO posteriors.

    Attributes
    ----------
    clips : Clips
        N clips (float64, road frame; the ego is the target's merger).
    alpha : (N,) float64 ndarray
        True SVO of the target at the prediction origin [rad] (the simulator's truth table).
    draws : (N, S) float64 ndarray
        Posterior α draws [rad] from the target's last history window (grid method).
    post_mean, post_sd : (N,) float64 ndarrays
        Posterior mean and sd [rad].
    merges : (N,) bool ndarray
        Whether the merger changes into the target's lane.
    timings : dict
        Wall times [s]: ``sim_s`` (simulation), ``posterior_s`` (windows and estimation).
    """

    clips: Clips
    alpha: np.ndarray
    draws: np.ndarray
    post_mean: np.ndarray
    post_sd: np.ndarray
    merges: np.ndarray
    timings: dict

    def __len__(self):
        return len(self.clips)


def scene_recordings(tracks: pd.DataFrame, per_scene: int, name_of) -> pd.DataFrame:
    """Split one batched simulation of many scenes into one recording per scene.

    Scene s holds vehicle ids ``per_scene · s + 1 … per_scene · (s + 1)``; its recording is
    ``name_of(s)``. Rows are sorted by (recording, vehicle, frame); ``attrs`` are kept."""
    attrs = dict(tracks.attrs)
    scene = (tracks["vehicle_id"].to_numpy() - 1) // int(per_scene)
    out = tracks.assign(recording=[name_of(s) for s in scene])
    out = out.sort_values(["recording", "vehicle_id", "frame"], kind="stable").reset_index(drop=True)
    out.attrs = attrs
    return out


def prediction_scenes(
    n_scenes, rng, alphas=PREDICTION_ALPHAS, speed=(8.0, 14.0), closing=(3.0, 5.0), merge_prob=0.75
):
    """The vehicles of ``n_scenes`` merge scenes (see the module docstring).

    Parameters
    ----------
    n_scenes : int
        Scenes; scene s occupies ids ``3s + 1`` (target), ``3s + 2`` (merger), ``3s + 3``
        (optional background car) and starts at x = ``s × SCENE_SPACING`` [m].
    rng : numpy.random.Generator
        Draws the α assignment (``alphas`` repeated over the scenes, then shuffled), speeds,
        passing and lane-change times, whether the merger merges and the background car.
    alphas, speed, closing, merge_prob
        As :func:`prediction_dataset`.

    Returns
    -------
    (vehicles, merges) : list of :class:`~svo_infer.sim.Vehicle`, (n_scenes,) bool ndarray.
    """
    vehicles, merges = [], np.zeros(n_scenes, bool)
    alpha_of = np.resize(np.asarray(alphas, dtype=float), n_scenes)
    rng.shuffle(alpha_of)
    for s in range(n_scenes):
        off = s * SCENE_SPACING
        v0 = float(rng.uniform(*speed))
        dv = float(rng.uniform(*closing))
        t_pass = float(rng.uniform(2.6, 3.6))
        t_lc = t_pass + float(rng.uniform(0.3, 1.0))
        merges[s] = rng.random() < merge_prob
        vehicles.append(
            Vehicle(
                3 * s + 1,
                x=off,
                vx=v0,
                lane=2,
                desired_speed=v0,
                controller="maxent",
                alpha=float(alpha_of[s]),
            )
        )
        vehicles.append(
            Vehicle(
                3 * s + 2,
                x=off - dv * t_pass,
                vx=v0 + dv,
                lane=3,
                desired_speed=v0 + dv,
                controller="idm",
                lane_changes=[(t_lc, 3.0, 2)] if merges[s] else [],
            )
        )
        if rng.random() < 0.5:
            vl = v0 + float(rng.uniform(-1.0, 3.0))
            vehicles.append(
                Vehicle(
                    3 * s + 3,
                    x=off + float(rng.uniform(-20.0, 30.0)),
                    vx=vl,
                    lane=1,
                    desired_speed=vl,
                    controller="idm",
                )
            )
    return vehicles, merges


def prediction_dataset(
    n_scenes: int = 400,
    seed: int = 0,
    *,
    alphas=PREDICTION_ALPHAS,
    merge_prob: float = 0.75,
    speed=(8.0, 14.0),
    closing=(3.0, 5.0),
    duration: float = 8.0,
    stride: int = 5,
    noise: float = 1.0,
    reward: dict | None = None,
    draws: int = 100,
    grid_size: int = 256,
    progress: bool = True,
) -> PredictionData:
    """Simulated merge clips whose futures depend on the target's SVO, with true α and the
    SVO posterior draws of each clip (see the module docstring).

    Parameters
    ----------
    n_scenes : int, default 400
        Scenes (one target each). With ``duration`` 8 s each target gives one clip (origin
        2.8 s); a longer duration gives one more clip per ``stride`` frames.
    seed : int, default 0
        Seeds the scenes, the simulator's MaxEnt noise and the posterior draws.
    alphas : sequence of float, default :data:`PREDICTION_ALPHAS`
        SVO values [rad], assigned in turn to the targets (then shuffled).
    merge_prob : float, default 0.75
        Probability that the merger changes into the target's lane.
    speed, closing : (float, float), default (8, 14) and (3, 5)
        Ranges [m/s] of the target's speed (= desired speed) and of the merger's excess speed.
    duration : float, default 8.0
        Simulated seconds (≥ 7.8: 15 history + 25 future frames at 5 Hz from t = 0).
    stride : int, default 5
        Clip stride [frames at 5 Hz].
    noise : float, default 1.0
        The simulator's MaxEnt noise scale.
    reward : dict, optional
        Reward weights for simulation and estimation (default :data:`PREDICTION_REWARD`).
    draws : int, default 100
        Posterior draws per clip.
    grid_size : int, default 256
        Grid points of the posterior quadrature.
    progress : bool, default False
        Progress bars of the estimator.

    Returns
    -------
    PredictionData

    Raises
    ------
    ValueError
        ``n_scenes`` < 1 or ``duration`` < 7.8 s.
    RuntimeError
        No clip has its merger as ego, or the truth table misses a clip origin.
    """
    if n_scenes < 1:
        raise ValueError(f"prediction_dataset: n_scenes must be >= 1, found {n_scenes}")
    if duration < 7.8 - 1e-9:
        raise ValueError(
            f"prediction_dataset: duration must be >= 7.8 s (one clip), found {duration}"
        )
    seed = int(seed)
    rng = np.random.default_rng(seed)
    vehicles, merges = prediction_scenes(int(n_scenes), rng, alphas, speed, closing, merge_prob)
    reward = RewardModel(dict(reward if reward is not None else PREDICTION_REWARD))
    t0 = time.perf_counter()
    tracks, truth = simulate(
        vehicles,
        float(duration),
        hz=10.0,
        seed=seed,
        noise=float(noise),
        reward=reward,
        max_neighbours=1,
        recording="sim",
        name="diffusion-merge",
    )
    sim_s = time.perf_counter() - t0
    tracks = scene_recordings(tracks, 3, lambda s: f"sim{seed}-{s:05d}")
    attrs = dict(tracks.attrs)
    tracks = assign_neighbours(tracks, only_missing=False)
    tracks.attrs = attrs
    # filtered before thinning, as when the predictor's published figures were made (the default
    # now thins a simulator's table onto its knots: resample.band_limited)
    t5 = resample(tracks, 5, antialias=True)

    cl = clips(t5, history=15, future=25, stride=int(stride), max_neighbours=4)
    keep = (cl.target_id % 3 == 1) & (cl.ego_id == cl.target_id + 1)
    cl = cl[np.flatnonzero(keep)]
    if len(cl) == 0:
        raise RuntimeError("prediction_dataset: no target clip has its merger as ego")
    # the true alpha at the prediction origin (truth rows at the clip's last history time)
    tk = pd.DataFrame(
        {"vehicle_id": truth["vehicle_id"].to_numpy(), "k": np.rint(truth["t"] * 10).astype(int)}
    )
    tk["alpha"] = truth["alpha"].to_numpy()
    tk = tk.drop_duplicates(["vehicle_id", "k"]).set_index(["vehicle_id", "k"])["alpha"]
    alpha = tk.reindex(
        pd.MultiIndex.from_arrays([cl.target_id.astype(int), np.rint(cl.t0 * 10).astype(int)])
    ).to_numpy(np.float64)
    if np.isnan(alpha).any():
        raise RuntimeError("prediction_dataset: truth table misses some clip origins")
    # SVO posterior from the target's window of 15 frames ending at the origin
    t1 = time.perf_counter()
    desired = truth.drop_duplicates("vehicle_id").set_index("vehicle_id")["desired_speed"]
    w = windows(
        t5,
        vehicle_id=sorted(set(cl.target_id.tolist())),
        length=15,
        desired_speed=desired,
    )
    wkey = {
        (str(r), int(v), round(float(t), 3)): i
        for i, (r, v, t) in enumerate(zip(w.recording, w.vehicle_id, w.t_end, strict=True))
    }
    sel = np.array(
        [
            wkey[(str(r), int(v), round(float(t), 3))]
            for r, v, t in zip(cl.recording, cl.target_id, cl.t0, strict=True)
        ]
    )
    w = w[sel]
    post = estimate(
        w,
        reward=reward,
        sampler=Grid(grid_size=int(grid_size), num_chains=1, num_samples=int(draws)),
        seed=seed,
        progress=progress,
        warn=False,
    )
    post_s = time.perf_counter() - t1
    post_draws = np.asarray(post.draws, dtype=np.float64).reshape(-1, len(cl)).T.copy()
    scene_of = (cl.target_id.astype(int) - 1) // 3
    return PredictionData(
        clips=cl,
        alpha=alpha,
        draws=post_draws,
        post_mean=np.asarray(post.mean, dtype=np.float64).reshape(-1),
        post_sd=np.asarray(post.sd, dtype=np.float64).reshape(-1),
        merges=np.asarray(merges[scene_of], bool),
        timings={"sim_s": sim_s, "posterior_s": post_s},
    )
