"""Prediction clips from the project simulator (:mod:`svo_infer.sim`) with true and posterior α.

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
(:data:`SIM_REWARD`: ``proximity`` 30, ``effort`` 2), and the SVO posterior is computed with
the same reward. Measured (96 scenes, noise 1): the future deviation from constant velocity
at +5 s is about −0.5, −3, −5 and −6 m for α = 0, π/4, π/2, 3π/4, with the history speed change
≲ 0.3 m/s for every α.

Pipeline: simulate at 10 Hz → a recording per scene (neighbours recomputed with
:func:`svo_infer.data.assign_neighbours`) → :func:`svo_infer.data.resample` to 5 Hz →
:func:`svo_infer.data.clips` (history 15, future 25), keeping the targets' clips whose ego is
their merger → the true α from the truth table at each clip's last history frame → the SVO
posterior of the target's window of 15 frames ending at the prediction origin
(:func:`svo_infer.data.windows`, :func:`svo_infer.estimate` with ``method="grid"``), as
(N, S) draws. Results are cached in an ``.npz`` (keyed by every parameter) under
``cache_dir`` (default ``$SVO_INFER_CACHE`` or ``<tempdir>/svo_infer_cache``); pass
``cache_dir=False`` to always regenerate.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd
import torch

from svo_infer.data.containers import Clips

__all__ = ["SimClips", "simulated_clips", "SIM_ALPHAS", "SIM_REWARD"]

SIM_ALPHAS = (0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4)
SIM_REWARD = {"proximity": 30.0, "effort": 2.0}
_VERSION = 1
_SPACING = 1000.0  # [m] between scenes
_ORIGIN_T = 2.8  # [s] prediction origin of the first clip (history 15 frames at 5 Hz)


@dataclass
class SimClips:
    """What :func:`simulated_clips` returns.

    Attributes
    ----------
    clips : Clips
        N clips (float64, road frame; the ego is the merger).
    alpha : (N,) numpy array
        True SVO of the target at the prediction origin [rad] (truth table).
    draws : (N, S) numpy array
        Posterior α draws [rad] from the target's last history window (grid method).
    post_mean, post_sd : (N,) numpy arrays
        Posterior mean and sd [rad].
    merges : (N,) bool numpy array
        Whether the merger changes into the target's lane.
    info : dict
        Parameters, timings [s] (``sim_s``, ``posterior_s``) and whether it came from cache.
    """

    clips: Clips
    alpha: np.ndarray
    draws: np.ndarray
    post_mean: np.ndarray
    post_sd: np.ndarray
    merges: np.ndarray
    info: dict

    def __len__(self):
        return len(self.clips)

    def __getitem__(self, idx):
        idx = np.arange(len(self))[idx] if not isinstance(idx, np.ndarray) else idx
        return SimClips(
            self.clips[idx],
            self.alpha[idx],
            self.draws[idx],
            self.post_mean[idx],
            self.post_sd[idx],
            self.merges[idx],
            dict(self.info),
        )

    def index_of(self, clips: Clips) -> np.ndarray:
        """Positions in this set of the clips of a subset (e.g. a part of
        :func:`svo_infer.data.split`), matched on (recording, target_id, start_frame)."""
        key = {
            (str(r), int(v), int(f)): i
            for i, (r, v, f) in enumerate(
                zip(self.clips.recording, self.clips.target_id, self.clips.start_frame, strict=True)
            )
        }
        return np.array(
            [
                key[(str(r), int(v), int(f))]
                for r, v, f in zip(clips.recording, clips.target_id, clips.start_frame, strict=True)
            ],
            dtype=np.int64,
        )


def _scenes(n_scenes, rng, alphas, speed, closing, merge_prob):
    from svo_infer.sim import Vehicle

    vehicles, merges = [], np.zeros(n_scenes, bool)
    alpha_of = np.resize(np.asarray(alphas, dtype=float), n_scenes)
    rng.shuffle(alpha_of)
    for s in range(n_scenes):
        off = s * _SPACING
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


def _generate(p, progress=False):
    import time

    from svo_infer.data import assign_neighbours, clips, resample, windows
    from svo_infer.inference import estimate
    from svo_infer.reward import RewardModel
    from svo_infer.sim import simulate

    rng = np.random.default_rng(p["seed"])
    vehicles, merges = _scenes(
        p["n_scenes"], rng, p["alphas"], p["speed"], p["closing"], p["merge_prob"]
    )
    reward = RewardModel(dict(p["reward"]))
    t0 = time.perf_counter()
    tracks, truth = simulate(
        vehicles,
        p["duration"],
        hz=10.0,
        seed=p["seed"],
        noise=p["noise"],
        reward=reward,
        max_neighbours=1,
        recording="sim",
        name="diffusion-merge",
    )
    sim_s = time.perf_counter() - t0
    attrs = dict(tracks.attrs)
    scene = (tracks["vehicle_id"].to_numpy() - 1) // 3
    tracks = tracks.assign(recording=[f"sim{p['seed']}-{s:05d}" for s in scene])
    tracks = tracks.sort_values(["recording", "vehicle_id", "frame"], kind="stable")
    tracks = tracks.reset_index(drop=True)
    tracks.attrs = attrs
    tracks = assign_neighbours(tracks, only_missing=False)
    tracks.attrs = attrs
    t5 = resample(tracks, 5)

    cl = clips(t5, history=15, future=25, stride=p["stride"], max_neighbours=4)
    keep = (cl.target_id % 3 == 1) & (cl.ego_id == cl.target_id + 1)
    cl = cl[np.flatnonzero(keep)]
    if len(cl) == 0:
        raise RuntimeError("simulated_clips: no target clip has its merger as ego")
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
        raise RuntimeError("simulated_clips: truth table misses some clip origins")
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
        method="grid",
        num_chains=1,
        num_samples=p["draws"],
        grid_size=p["grid_size"],
        seed=p["seed"],
        progress=progress,
        warn=False,
    )
    post_s = time.perf_counter() - t1
    draws = np.asarray(post.draws).reshape(-1, len(cl)).T.copy()
    scene_of = (cl.target_id.astype(int) - 1) // 3
    return {
        "clips": cl,
        "alpha": alpha,
        "draws": draws,
        "post_mean": np.asarray(post.mean, dtype=np.float64).reshape(-1),
        "post_sd": np.asarray(post.sd, dtype=np.float64).reshape(-1),
        "merges": merges[scene_of],
        "sim_s": sim_s,
        "posterior_s": post_s,
    }


# ------------------------------------------------------------------ cache (.npz, no pickle)
def _save(path, d):
    cl = d["clips"]
    arrays = {}
    for f in fields(Clips):
        v = getattr(cl, f.name)
        if isinstance(v, torch.Tensor):
            arrays["clips." + f.name] = v.numpy()
        elif isinstance(v, np.ndarray):
            arrays["clips." + f.name] = v.astype(str) if v.dtype == object else v
    arrays["clips.dt"] = np.array(float(cl.dt))
    arrays["clips.report"] = np.array(json.dumps(cl.report))
    for k in ("alpha", "draws", "post_mean", "post_sd", "merges"):
        arrays[k] = d[k]
    arrays["timings"] = np.array([d["sim_s"], d["posterior_s"]])
    tmp = path + f".{os.getpid()}.tmp.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def _load(path):
    with np.load(path, allow_pickle=False) as z:
        kw = {}
        for f in fields(Clips):
            key = "clips." + f.name
            if f.name == "dt":
                kw["dt"] = float(z[key])
            elif f.name == "report":
                kw["report"] = json.loads(str(z[key]))
            elif f.name in ("recording",):
                kw[f.name] = z[key].astype(str)
            elif f.name in Clips._meta_fields:
                kw[f.name] = z[key]
            else:
                kw[f.name] = torch.as_tensor(z[key])
        out = {k: z[k] for k in ("alpha", "draws", "post_mean", "post_sd", "merges")}
        out["clips"] = Clips(**kw)
        out["sim_s"], out["posterior_s"] = (float(x) for x in z["timings"])
    return out


def _cache_dir(cache_dir):
    if cache_dir is False:
        return None
    if cache_dir is None:
        cache_dir = os.environ.get("SVO_INFER_CACHE") or os.path.join(
            tempfile.gettempdir(), "svo_infer_cache"
        )
    return os.fspath(cache_dir)


def simulated_clips(
    n_scenes: int = 400,
    seed: int = 0,
    *,
    alphas=SIM_ALPHAS,
    merge_prob: float = 0.75,
    speed=(8.0, 14.0),
    closing=(3.0, 5.0),
    duration: float = 8.0,
    stride: int = 5,
    noise: float = 1.0,
    reward: dict | None = None,
    draws: int = 100,
    grid_size: int = 256,
    cache_dir=None,
    progress: bool = False,
) -> SimClips:
    """Simulator merge clips whose futures depend on the target's SVO; see the module docstring.

    Parameters
    ----------
    n_scenes : int, default 400
        Scenes (one target each). With ``duration`` 8 s each target gives one clip (origin
        2.8 s); a longer duration gives one more clip per ``stride`` frames.
    seed : int, default 0
        Seeds the scenes, the simulator's MaxEnt noise and the posterior draws.
    alphas : sequence of float
        SVO values [rad], assigned in turn to the targets (then shuffled).
    merge_prob : float, default 0.75
        Probability that the merger changes into the target's lane.
    speed, closing : (float, float)
        Ranges [m/s] of the target's speed (= desired speed) and of the merger's excess speed.
    duration : float, default 8.0
        Simulated seconds (≥ 8: 15 history + 25 future frames at 5 Hz from t = 0).
    stride : int, default 5
        Clip stride [frames at 5 Hz].
    noise : float, default 1.0
        The simulator's MaxEnt noise scale.
    reward : dict, optional
        Reward weights for simulation and estimation (default :data:`SIM_REWARD`).
    draws : int, default 100
        Posterior draws per clip.
    grid_size : int, default 256
        Grid points of the posterior quadrature.
    cache_dir : path, None or False
        Where the ``.npz`` cache lives (None: ``$SVO_INFER_CACHE`` or
        ``<tempdir>/svo_infer_cache``; False: no cache).
    progress : bool
        Progress bars of the estimator.
    """
    if n_scenes < 1:
        raise ValueError(f"simulated_clips: n_scenes must be >= 1, found {n_scenes}")
    if duration < 7.8 - 1e-9:
        raise ValueError(f"simulated_clips: duration must be >= 7.8 s (one clip), found {duration}")
    p = {
        "version": _VERSION,
        "n_scenes": int(n_scenes),
        "seed": int(seed),
        "alphas": [float(a) for a in alphas],
        "merge_prob": float(merge_prob),
        "speed": [float(s) for s in speed],
        "closing": [float(s) for s in closing],
        "duration": float(duration),
        "stride": int(stride),
        "noise": float(noise),
        "reward": {k: float(v) for k, v in sorted((reward or SIM_REWARD).items())},
        "draws": int(draws),
        "grid_size": int(grid_size),
    }
    key = hashlib.sha1(json.dumps(p, sort_keys=True).encode()).hexdigest()[:16]
    cdir = _cache_dir(cache_dir)
    path = None if cdir is None else os.path.join(cdir, f"simclips-{key}.npz")
    cached = False
    d = None
    if path is not None and os.path.exists(path):
        try:
            d = _load(path)
            cached = True
        except Exception:  # a corrupt or stale file: regenerate
            d = None
    if d is None:
        d = _generate(p, progress=progress)
        if path is not None:
            os.makedirs(cdir, exist_ok=True)
            _save(path, d)
    info = dict(p, cached=cached, cache_path=path, sim_s=d["sim_s"], posterior_s=d["posterior_s"])
    return SimClips(
        d["clips"],
        np.asarray(d["alpha"], np.float64),
        np.asarray(d["draws"], np.float64),
        np.asarray(d["post_mean"], np.float64),
        np.asarray(d["post_sd"], np.float64),
        np.asarray(d["merges"], bool),
        info,
    )
