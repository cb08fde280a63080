"""Prediction clips from the project simulator with true and posterior α, cached for training.

The data come from :func:`svo_infer.sim.prediction_dataset` (merge scenes whose targets'
futures depend on their SVO; the scene design, simulation and SVO estimation live there).
This module only caches them and wraps them for the predictor (:class:`SimClips`: slicing,
matching a :func:`svo_infer.data.split` part back to its rows).

Cache: two files per parameter set (keyed by every parameter of ``prediction_dataset``,
defaults included) under ``cache_dir`` (default :func:`svo_infer.cache_directory`:
``$SVO_INFER_CACHE`` or ``./.cache/svo_infer``; ``cache_dir=False``: always regenerate),
both ``.npz`` without pickles and readable by ``svo-infer predict``:
``simclips-KEY-clips.npz`` (:meth:`Clips.save <svo_infer.data.containers.Clips.save>`; the
``--clips`` file) and ``simclips-KEY-alpha.npz`` (``draws`` (N, S) — the ``--alpha`` file —
plus ``alpha``, ``post_mean``, ``post_sd``, ``merges``, ``timings``).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
from dataclasses import dataclass

import numpy as np

from svo_infer import Clips, atomic_write, cache_directory
from svo_infer.sim import PREDICTION_ALPHAS, PREDICTION_REWARD, prediction_dataset

__all__ = ["SimClips", "simulated_clips", "SIM_ALPHAS", "SIM_REWARD"]

SIM_ALPHAS = PREDICTION_ALPHAS
SIM_REWARD = PREDICTION_REWARD
_VERSION = 3  # 2: clips in Clips.save format, a separate α file; 3: key from the signature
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
    atomic_write(stem + "-alpha.npz", lambda tmp: np.savez_compressed(tmp, **arrays))


def _load(stem):
    cl = Clips.load(stem + "-clips.npz")
    with np.load(stem + "-alpha.npz", allow_pickle=False) as z:
        out = {k: z[k] for k in _ARRAYS}
        sim_s, posterior_s = (float(x) for x in z["timings"])
    if any(len(v) != len(cl) for v in out.values()):
        raise ValueError(f"{stem}: clips and α arrays differ in length")
    return cl, out, {"sim_s": sim_s, "posterior_s": posterior_s}


def _json_ready(v):
    """``v`` as plain JSON values for the cache key: mappings sorted by key, sequences as
    lists, numpy scalars as Python numbers."""
    if isinstance(v, dict):
        return {str(k): _json_ready(x) for k, x in sorted(v.items())}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_json_ready(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _parameters(n_scenes, seed, kwargs) -> dict:
    """Every parameter of :func:`prediction_dataset` for this call, defaults filled in
    (``progress`` left out, ``reward=None`` as the reward it stands for); a wrong keyword
    raises ``TypeError`` naming it."""
    sig = inspect.signature(prediction_dataset)
    try:
        bound = sig.bind(n_scenes, seed, **kwargs)
    except TypeError as exc:
        raise TypeError(
            f"simulated_clips: {exc}; prediction_dataset takes {', '.join(sig.parameters)}"
        ) from None
    bound.apply_defaults()
    p = dict(bound.arguments)
    p.pop("progress", None)
    if p["reward"] is None:
        p["reward"] = SIM_REWARD
    return _json_ready(p)


def simulated_clips(
    n_scenes: int = 400, seed: int = 0, *, cache_dir=None, progress: bool = False, **kwargs
) -> SimClips:
    """:func:`svo_infer.sim.prediction_dataset` ``(n_scenes, seed, progress=progress,
    **kwargs)`` (its parameters and defaults; the same results for the same seed), cached
    and wrapped as :class:`SimClips`.

    What this adds: ``cache_dir`` (path, None or False), the folder of the ``.npz`` cache
    files (see the module docstring; None: :func:`svo_infer.cache_directory`; False: no
    cache), and ``info`` on the result: the parameters, whether it came from the cache
    (``cached``, ``cache_path``) and the timings [s].
    """
    p = {"version": _VERSION, **_parameters(n_scenes, seed, kwargs)}
    key = hashlib.sha1(json.dumps(p, sort_keys=True).encode()).hexdigest()[:16]
    cdir = None if cache_dir is False else cache_directory(cache_dir)
    stem = None if cdir is None else os.path.join(cdir, f"simclips-{key}")
    loaded = None
    if stem is not None and os.path.exists(stem + "-alpha.npz"):
        try:
            loaded = _load(stem)
        except Exception:  # a corrupt or stale entry: regenerate
            loaded = None
    if loaded is None:
        data = prediction_dataset(n_scenes, seed, progress=progress, **kwargs)
        if stem is not None:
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
