"""Prediction clips from the project simulator with true and posterior α, cached for training.

The data come from :func:`svo_infer.sim.prediction_dataset` (merge scenes whose targets'
futures depend on their SVO; the scene design, simulation and SVO estimation live there).
This module only caches them and wraps them for the predictor (:class:`SimClips`: slicing,
matching a :func:`svo_infer.data.split` part back to its rows).

Cache: two files per parameter set (keyed by every parameter) under ``cache_dir`` (default
``$SVO_INFER_CACHE`` or ``<tempdir>/svo_infer_cache``; ``cache_dir=False``: always
regenerate), both ``.npz`` without pickles and readable by ``svo-infer predict``:
``simclips-KEY-clips.npz`` (:meth:`Clips.save <svo_infer.data.containers.Clips.save>`; the
``--clips`` file) and ``simclips-KEY-alpha.npz`` (``draws`` (N, S) — the ``--alpha`` file —
plus ``alpha``, ``post_mean``, ``post_sd``, ``merges``, ``timings``).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import uuid
from dataclasses import dataclass

import numpy as np

from svo_infer import Clips
from svo_infer.sim import PREDICTION_ALPHAS, PREDICTION_REWARD, prediction_dataset

__all__ = ["SimClips", "simulated_clips", "SIM_ALPHAS", "SIM_REWARD"]

SIM_ALPHAS = PREDICTION_ALPHAS
SIM_REWARD = PREDICTION_REWARD
_VERSION = 2  # 2: clips in Clips.save format, a separate α file
_ARRAYS = ("alpha", "draws", "post_mean", "post_sd", "merges")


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
        return self.clips.positions_of(clips)


# ------------------------------------------------------------------ cache (.npz, no pickle)
def _save(stem, data):
    """Write ``stem-clips.npz`` then ``stem-alpha.npz`` (the latter last: its presence marks
    a complete entry)."""
    data.clips.save(stem + "-clips.npz", compress=True)
    arrays = {k: getattr(data, k) for k in _ARRAYS}
    arrays["timings"] = np.array([data.timings["sim_s"], data.timings["posterior_s"]])
    tmp = f"{stem}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, stem + "-alpha.npz")
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _load(stem):
    cl = Clips.load(stem + "-clips.npz")
    with np.load(stem + "-alpha.npz", allow_pickle=False) as z:
        out = {k: z[k] for k in _ARRAYS}
        sim_s, posterior_s = (float(x) for x in z["timings"])
    if any(len(v) != len(cl) for v in out.values()):
        raise ValueError(f"{stem}: clips and α arrays differ in length")
    return cl, out, {"sim_s": sim_s, "posterior_s": posterior_s}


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
    """Simulator merge clips whose futures depend on the target's SVO, cached.

    The data are :func:`svo_infer.sim.prediction_dataset`'s (same parameters, same results
    for the same seed); see the module docstring for the cache.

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
        Where the ``.npz`` cache files live (None: ``$SVO_INFER_CACHE`` or
        ``<tempdir>/svo_infer_cache``; False: no cache).
    progress : bool
        Progress bars of the estimator.
    """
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
    stem = None if cdir is None else os.path.join(cdir, f"simclips-{key}")
    loaded = None
    if stem is not None and os.path.exists(stem + "-alpha.npz"):
        try:
            loaded = _load(stem)
        except Exception:  # a corrupt or stale entry: regenerate
            loaded = None
    if loaded is None:
        kw = {k: v for k, v in p.items() if k not in ("version", "n_scenes", "seed")}
        data = prediction_dataset(p["n_scenes"], p["seed"], progress=progress, **kw)
        if stem is not None:
            os.makedirs(cdir, exist_ok=True)
            _save(stem, data)
        cl, arrays, timings = data.clips, {k: getattr(data, k) for k in _ARRAYS}, data.timings
    else:
        cl, arrays, timings = loaded
    info = dict(p, cached=loaded is not None, cache_path=stem, **timings)
    return SimClips(
        cl,
        np.asarray(arrays["alpha"], np.float64),
        np.asarray(arrays["draws"], np.float64),
        np.asarray(arrays["post_mean"], np.float64),
        np.asarray(arrays["post_sd"], np.float64),
        np.asarray(arrays["merges"], bool),
        info,
    )
