"""Two-interaction scenes: the SVO shown in an earlier interaction predicts a later one.

Why. In a one-interaction clip (:mod:`svo_infer.sim.prediction`) the target's history before
the prediction origin is steady cruising, so its SVO posterior is about the prior and an
SVO-conditioned predictor can gain nothing from it (measured: posterior-α minADE 0.968 m
against 0.845 m for the vanilla model and 0.483 m with the true α). Real drivers are observed
for longer than a clip's 3 s: the same driver (constant α) has usually met somebody before.
Here every target meets **two** mergers, and the clip predicts the second meeting while the
SVO posterior is estimated from the driver's whole track up to the prediction origin — which
contains the first meeting, whose response reveals α.

Scene ``s`` (vehicles ``10 s + 1 …``, ``SCENE_SPACING`` apart on one simulated road, all
scenes of a chunk in one :func:`~svo_infer.sim.simulate` call):

* **target** ``10s+1``: a MaxEnt driver (receding horizon, ``commit=1``) in lane 2 at
  ``v0 ~ U(speed)`` = its desired speed, SVO ``α ~ U(alpha_range)`` constant over the scene;
  its rationality β is the chunk's (below);
* **merger 1** ``10s+2`` (IDM, lane 3, faster by ``U(closing)``) draws level at
  ``t1 ~ U(2.6, 3.6)`` s and with probability ``merge_prob`` cuts into lane 2 in front of the
  target (3 s minimum-jerk lane change starting ``U(0.3, 1)`` s after ``t1``), then moves on
  to lane 1 at ``U(7, 8)`` s so that it has left lane 2 before the second meeting;
* **merger 2** ``10s+3`` (IDM, lane 3, faster by ``U(closing)``), the clip's **ego**: draws
  level at ``t2 ~ U(10.6, 11.6)`` s and with probability ``merge_prob`` cuts in the same way;
  its observed future is the plan;
* with probability 0.5 a **leader** ``10s+4`` (IDM) 45–70 m ahead in lane 2 at
  ``v0 + U(0, 2)`` m/s (car following), and with probability 0.5 a **background** car
  ``10s+5`` in lane 1 (IDM) 60–90 m behind.

Clips: history 15 + future 25 frames at 5 Hz with origins ``ORIGINS`` (10.4 s and 11.2 s:
two clips per target, both before merger 2's lane change ends); the ego is merger 2, the
neighbours the other vehicles of the scene (K = 3, masked where absent). Clips are built
directly from the 5 Hz tracks (the ego is known, so no selection rule of
:func:`svo_infer.data.clips` is needed).

Posterior (known truth: ``alpha`` and ``beta`` per clip): the target's 5 Hz windows of
15 frames with stride ``window_stride`` from t = 0 to the origin, combined by
:func:`svo_infer.track_windows` with ``update="exact"`` (the product of the window
likelihoods, overlaps shared) under :data:`PREDICTION_REWARD`, the Laplace expansion at the
optimum, longitudinal actions and the rationality prior Gamma(2, 2) on β integrated out —
the posterior of α given everything the driver did up to the origin. The posterior of the
**last window alone** (``window_*``: what a clip-only estimator sees) is kept for comparison.

Rationality β varies across drivers: each chunk of ``chunk_size`` scenes draws
``β ∈ BETAS`` (noise ``1/√β`` of the MaxEnt draw, which is exactly a MaxEnt driver with
reward β R_α: the optimum does not depend on β).

Generation is chunked, seeded per chunk (``seed · 100003 + chunk``), cached as one ``.npz``
per chunk (written atomically, so a crashed run resumes at the first missing chunk) and can
run its chunks on Dask workers (``client``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from svo_infer.data import resample
from svo_infer.data import windows as make_windows
from svo_infer.data.containers import Clips
from svo_infer.data.files import atomic_write, cache_directory
from svo_infer.infer import Grid, estimate
from svo_infer.model import LikelihoodSpec, RationalityPrior
from svo_infer.model.reward import RewardModel
from svo_infer.sim.core import Vehicle, simulate
from svo_infer.sim.prediction import PREDICTION_REWARD, scene_recordings
from svo_infer.temporal import track_windows

__all__ = [
    "InteractionData",
    "interaction_scenes",
    "interaction_chunk",
    "interaction_dataset",
    "ORIGINS",
    "BETAS",
    "ALPHA_RANGE",
]

ORIGINS = (9.8, 11.2)  # [s] prediction origins (last history frame) of each target's clips
BETAS = (0.5, 1.0, 2.0)  # rationality of the MaxEnt targets (one per chunk)
ALPHA_RANGE = (0.0, 3 * math.pi / 4)  # [rad] SVO of the targets, uniform
SCENE_SPACING = 1500.0  # [m] between scenes on the one simulated road
DURATION = 16.4  # [s] simulated: the last origin + 5 s of future (+ a margin)
_ARRAYS = (
    "alpha",
    "beta",
    "draws",
    "post_mean",
    "post_sd",
    "window_draws",
    "window_mean",
    "window_sd",
    "merge1",
    "merge2",
    "scene",
)
_VERSION = 1


@dataclass
class InteractionData:
    """N clips of second meetings with known truth and SVO posteriors.

    Attributes
    ----------
    clips : Clips
        Road frame, float64; the ego is merger 2 (``target_id + 2``).
    alpha, beta : (N,) float64
        True SVO [rad] and rationality of the target.
    draws : (N, S) float64
        α posterior draws [rad] from the target's whole track up to the origin.
    post_mean, post_sd : (N,) float64
    window_draws, window_mean, window_sd : the same from the last window only.
    merge1, merge2 : (N,) bool
        Whether merger 1 / merger 2 cut into the target's lane.
    scene : (N,) int64
        Global scene index (chunk · chunk_size + scene in chunk).
    info : dict
        Parameters, per-chunk timings [s], how many chunks came from the cache.
    """

    clips: Clips
    alpha: np.ndarray
    beta: np.ndarray
    draws: np.ndarray
    post_mean: np.ndarray
    post_sd: np.ndarray
    window_draws: np.ndarray
    window_mean: np.ndarray
    window_sd: np.ndarray
    merge1: np.ndarray
    merge2: np.ndarray
    scene: np.ndarray
    info: dict

    def __len__(self):
        return len(self.clips)

    def __getitem__(self, idx):
        idx = np.arange(len(self))[idx] if not isinstance(idx, np.ndarray) else idx
        kw = {k: getattr(self, k)[idx] for k in _ARRAYS}
        return InteractionData(clips=self.clips[idx], info=dict(self.info), **kw)

    def index_of(self, clips: Clips) -> np.ndarray:
        """Rows of a subset's clips (e.g. a part of :func:`svo_infer.data.split`), matched on
        (recording, target_id, start_frame)."""
        return self.clips.positions_of(clips)


def interaction_scenes(
    n_scenes, rng, alpha_range=ALPHA_RANGE, speed=(8.0, 14.0), closing=(3.0, 5.0), merge_prob=0.75
):
    """Vehicles of ``n_scenes`` two-meeting scenes (module docstring).

    Returns ``(vehicles, alpha (n,), merge1 (n,) bool, merge2 (n,) bool)``.
    """
    vehicles = []
    alpha = rng.uniform(alpha_range[0], alpha_range[1], n_scenes)
    m1 = rng.random(n_scenes) < merge_prob
    m2 = rng.random(n_scenes) < merge_prob
    for s in range(n_scenes):
        off = s * SCENE_SPACING
        v0 = float(rng.uniform(*speed))
        vehicles.append(
            Vehicle(
                10 * s + 1,
                x=off,
                vx=v0,
                lane=2,
                desired_speed=v0,
                controller="maxent",
                alpha=float(alpha[s]),
            )
        )
        # merger 1: level at t1, cuts in (maybe), then leaves for lane 1
        dv1, t1 = float(rng.uniform(*closing)), float(rng.uniform(2.6, 3.6))
        lc1 = []
        if m1[s]:
            lc1 = [
                (t1 + float(rng.uniform(0.3, 1.0)), 3.0, 2),
                (float(rng.uniform(7.0, 8.0)), 3.0, 1),
            ]
        vehicles.append(
            Vehicle(
                10 * s + 2,
                x=off - dv1 * t1,
                vx=v0 + dv1,
                lane=3,
                desired_speed=v0 + dv1,
                controller="idm",
                lane_changes=lc1,
            )
        )
        # merger 2 (the clip's ego): level at t2 (about the origins), cuts in (maybe)
        dv2, t2 = float(rng.uniform(*closing)), float(rng.uniform(10.6, 11.6))
        lc2 = [(t2 + float(rng.uniform(0.3, 1.0)), 3.0, 2)] if m2[s] else []
        vehicles.append(
            Vehicle(
                10 * s + 3,
                x=off - dv2 * t2,
                vx=v0 + dv2,
                lane=3,
                desired_speed=v0 + dv2,
                controller="idm",
                lane_changes=lc2,
            )
        )
        if rng.random() < 0.5:  # leader in the target's lane (car following)
            vl = v0 + float(rng.uniform(0.0, 2.0))
            vehicles.append(
                Vehicle(
                    10 * s + 4,
                    x=off + float(rng.uniform(45.0, 70.0)),
                    vx=vl,
                    lane=2,
                    desired_speed=vl,
                    controller="idm",
                )
            )
        if rng.random() < 0.5:  # background car in lane 1, behind
            vb = v0 + float(rng.uniform(-1.0, 3.0))
            vehicles.append(
                Vehicle(
                    10 * s + 5,
                    x=off - float(rng.uniform(60.0, 90.0)),
                    vx=vb,
                    lane=1,
                    desired_speed=vb,
                    controller="idm",
                )
            )
    return vehicles, alpha, m1, m2


def _states(t5, rec, vid):
    """(T, 6) states and frames of one vehicle in a 5 Hz table."""
    d = t5[(t5["recording"] == rec) & (t5["vehicle_id"] == vid)]
    return d["frame"].to_numpy(), d[["x", "y", "vx", "vy", "ax", "ay"]].to_numpy(np.float64)


def _build_clips(t5, recs, origins, hist=15, fut=25, k_nb=3):
    """Clips of every scene's target at every origin; ego = merger 2 (module docstring)."""
    by = {key: g for key, g in t5.groupby(["recording", "vehicle_id"], sort=False)}
    cols = ["x", "y", "vx", "vy", "ax", "ay"]
    out = {k: [] for k in ("th", "tf", "eh", "ef", "nh", "nm", "rec", "tid", "eid", "sf", "t0")}
    for s, rec in recs:
        tid = 10 * s + 1
        tg = by[(rec, tid)]
        eg = by[(rec, tid + 2)]
        tf_, tx = np.rint(tg["t"].to_numpy() * 5).astype(int), tg[cols].to_numpy(np.float64)
        ef_, ex = np.rint(eg["t"].to_numpy() * 5).astype(int), eg[cols].to_numpy(np.float64)
        frame_of = dict(zip(tf_.tolist(), tg["frame"].to_numpy().tolist(), strict=True))
        nbs = []
        for j in (1, 3, 4):
            g = by.get((rec, tid + j))
            if g is not None:
                nbs.append(
                    (np.rint(g["t"].to_numpy() * 5).astype(int), g[cols].to_numpy(np.float64))
                )
        for t0 in origins:
            f0 = int(round(t0 * 5))
            start = f0 - hist + 1
            fr = np.arange(start, f0 + fut + 1)
            it = np.searchsorted(tf_, fr)
            ie = np.searchsorted(ef_, fr)
            if (it >= len(tf_)).any() or (tf_[np.minimum(it, len(tf_) - 1)] != fr).any():
                continue
            if (ie >= len(ef_)).any() or (ef_[np.minimum(ie, len(ef_) - 1)] != fr).any():
                continue
            out["th"].append(tx[it[:hist]])
            out["tf"].append(tx[it[hist:], :2])
            out["eh"].append(ex[ie[:hist]])
            out["ef"].append(ex[ie[hist:], :2])
            nh = np.zeros((k_nb, hist, 6))
            nm = np.zeros((k_nb, hist), bool)
            for k, (nf, nx) in enumerate(nbs[:k_nb]):
                ii = np.searchsorted(nf, fr[:hist])
                ok = (ii < len(nf)) & (nf[np.minimum(ii, len(nf) - 1)] == fr[:hist])
                nh[k, ok] = nx[ii[ok]]
                nm[k] = ok
            out["nh"].append(nh)
            out["nm"].append(nm)
            out["rec"].append(rec)
            out["tid"].append(tid)
            out["eid"].append(tid + 2)
            out["sf"].append(int(frame_of[start]))
            out["t0"].append(f0 * 0.2)
    t = lambda a: torch.as_tensor(np.ascontiguousarray(np.stack(a)), dtype=torch.float64)  # noqa: E731
    return Clips(
        target_history=t(out["th"]),
        target_future=t(out["tf"]),
        ego_history=t(out["eh"]),
        ego_future=t(out["ef"]),
        neighbour_history=t(out["nh"]),
        neighbour_mask=torch.as_tensor(np.stack(out["nm"])),
        recording=np.array(out["rec"]),
        target_id=np.array(out["tid"], dtype=np.int64),
        ego_id=np.array(out["eid"], dtype=np.int64),
        start_frame=np.array(out["sf"], dtype=np.int64),
        t0=np.array(out["t0"], dtype=np.float64),
        dt=0.2,
        report={"generated": len(out["tid"])},
    )


def interaction_chunk(
    chunk: int,
    *,
    chunk_size: int = 200,
    seed: int = 0,
    alpha_range=ALPHA_RANGE,
    betas=BETAS,
    merge_prob: float = 0.75,
    reward: dict | None = None,
    window_stride: int = 7,
    draws: int = 100,
    grid_size: int = 256,
) -> dict:
    """Simulate and estimate one chunk; returns plain arrays (see :class:`InteractionData`)
    plus ``clips`` (a :class:`Clips`) and ``timings``. Pure function of its arguments."""
    cseed = int(seed) * 100003 + int(chunk)
    rng = np.random.default_rng(cseed)
    beta = float(betas[int(rng.integers(len(betas)))])
    vehicles, alpha, m1, m2 = interaction_scenes(
        int(chunk_size), rng, alpha_range, merge_prob=merge_prob
    )
    rw = RewardModel(dict(reward if reward is not None else PREDICTION_REWARD))
    t0 = time.perf_counter()
    tracks, truth = simulate(
        vehicles,
        DURATION,
        hz=10.0,
        seed=cseed,
        noise=1.0 / math.sqrt(beta),
        reward=rw,
        max_neighbours=1,
        recording="sim",
        name="two-interactions",
    )
    sim_s = time.perf_counter() - t0
    tracks = scene_recordings(tracks, 10, lambda s: f"ix{seed}-c{chunk:04d}-s{s:04d}")
    # filtered before thinning, as when the predictor's published figures were made (the default
    # now thins a simulator's table onto its knots: resample.band_limited)
    t5 = resample(tracks, 5, antialias=True)
    recs = [(s, f"ix{seed}-c{chunk:04d}-s{s:04d}") for s in range(int(chunk_size))]
    cl = _build_clips(t5, recs, ORIGINS)

    # posteriors: whole track up to each origin (exact product) and the last window alone
    t1 = time.perf_counter()
    desired = truth.drop_duplicates("vehicle_id").set_index("vehicle_id")["desired_speed"]
    desired.index = pd.MultiIndex.from_arrays(
        [[f"ix{seed}-c{chunk:04d}-s{(v - 1) // 10:04d}" for v in desired.index], desired.index]
    )
    ids = [(r, int(v)) for r, v in zip(cl.recording, cl.target_id, strict=True)]
    ids = list(dict.fromkeys(ids))
    t5w = t5[t5["t"] <= max(ORIGINS) + 1e-6]
    wins = make_windows(
        t5w, vehicle_id=ids, length=15, stride=int(window_stride), desired_speed=desired
    )
    spec = LikelihoodSpec(
        reward=rw,
        laplace="optimum",
        actions="longitudinal",
        rationality=RationalityPrior(),
    )
    sampler = Grid(grid_size=int(grid_size), num_chains=1, num_samples=int(draws))
    res = track_windows(
        wins, update="exact", likelihood=spec, sampler=sampler, seed=cseed, progress=False
    )
    tab = res.table.reset_index(drop=True)
    key = {
        (str(r), int(v), int(e)): i
        for i, (r, v, e) in enumerate(
            zip(tab["recording"], tab["vehicle_id"], tab["end_frame"], strict=True)
        )
    }
    fps = float(tracks.attrs.get("frame_rate", 10.0))  # frame numbers keep the source rate
    f0 = np.rint(cl.t0 * fps).astype(int)
    rows = np.array(
        [
            key[(str(r), int(v), int(f))]
            for r, v, f in zip(cl.recording, cl.target_id, f0, strict=True)
        ]
    )
    pd_all = np.asarray(res.posterior.draws, np.float64)
    pd_all = pd_all.reshape(-1, pd_all.shape[-1]).T
    # the last window alone (what an estimator restricted to the clip's history sees)
    wkey = {
        (str(r), int(v), int(e)): i
        for i, (r, v, e) in enumerate(
            zip(wins.recording, wins.vehicle_id, wins.end_frame, strict=True)
        )
    }
    wsel = np.array(
        [
            wkey[(str(r), int(v), int(f))]
            for r, v, f in zip(cl.recording, cl.target_id, f0, strict=True)
        ]
    )
    wpost = estimate(
        wins[wsel], likelihood=spec, sampler=sampler, seed=cseed, progress=False, warn=False
    )
    wd = np.asarray(wpost.draws, np.float64)
    wd = wd.reshape(-1, wd.shape[-1]).T
    post_s = time.perf_counter() - t1
    sc = (cl.target_id - 1) // 10
    return {
        "clips": cl,
        "alpha": alpha[sc].astype(np.float64),
        "beta": np.full(len(cl), beta),
        "draws": pd_all[rows].copy(),
        "post_mean": tab["mean"].to_numpy(np.float64)[rows],
        "post_sd": tab["sd"].to_numpy(np.float64)[rows],
        "window_draws": wd.copy(),
        "window_mean": np.asarray(wpost.mean, np.float64).reshape(-1),
        "window_sd": np.asarray(wpost.sd, np.float64).reshape(-1),
        "merge1": m1[sc],
        "merge2": m2[sc],
        "scene": (int(chunk) * int(chunk_size) + sc).astype(np.int64),
        "timings": np.array([sim_s, post_s]),
    }


# ---------------------------------------------------------------------- cache
def _save_chunk(stem, d):
    d["clips"].save(stem + "-clips.npz", compress=True)
    arrays = {k: d[k] for k in _ARRAYS + ("timings",)}
    # last: its presence marks a complete chunk
    atomic_write(stem + "-arrays.npz", lambda tmp: np.savez_compressed(tmp, **arrays))


def _load_chunk(stem):
    cl = Clips.load(stem + "-clips.npz")
    with np.load(stem + "-arrays.npz", allow_pickle=False) as z:
        d = {k: z[k] for k in _ARRAYS + ("timings",)}
    if any(len(d[k]) != len(cl) for k in _ARRAYS):
        raise ValueError(f"{stem}: clips and arrays differ in length")
    d["clips"] = cl
    return d


def _run_chunk(args):
    stem, c, kw = args
    d = interaction_chunk(c, **kw)
    if stem is not None:
        _save_chunk(stem, d)
    return d


def interaction_dataset(
    n_scenes: int = 3600,
    seed: int = 0,
    *,
    chunk_size: int = 200,
    alpha_range=ALPHA_RANGE,
    betas=BETAS,
    merge_prob: float = 0.75,
    reward: dict | None = None,
    window_stride: int = 7,
    draws: int = 100,
    grid_size: int = 256,
    cache_dir=None,
    client=None,
    progress: bool = True,
) -> InteractionData:
    """Two-meeting clips (module docstring): ``ceil(n_scenes / chunk_size)`` chunks, each
    simulated, estimated and cached (resumable); ``client`` (a ``dask.distributed.Client``)
    runs the missing chunks as Dask tasks, otherwise they run here one after another.

    Parameters
    ----------
    n_scenes : int, default 3600
        Scenes (one target, two clips each), rounded up to whole chunks.
    seed : int, default 0
        Seeds every chunk (``seed · 100003 + chunk``).
    chunk_size : int, default 200
        Scenes per chunk (one simulation, one batched posterior, one cache file).
    alpha_range : (float, float), default (0, 3π/4)
        Range [rad] of the targets' uniform SVO.
    betas : tuple of float, default :data:`BETAS`
        Rationalities drawn per chunk.
    merge_prob : float, default 0.75
        Probability that each merger cuts in.
    reward : dict, optional
        Weights for simulation and estimation (default :data:`PREDICTION_REWARD`).
    window_stride : int, default 2
        Stride [frames] of the estimation windows along the track.
    draws, grid_size : posterior draws per clip and grid points.
    cache_dir : path, None or False
        Folder of the chunk files (None: ``$SVO_INFER_CACHE`` or ``./.cache/svo_infer``;
        False: no cache).
    client : dask.distributed.Client, optional
    progress : bool
        tqdm over chunks.
    """
    if n_scenes < 1 or chunk_size < 1:
        raise ValueError(
            f"interaction_dataset: n_scenes and chunk_size must be >= 1, found "
            f"{n_scenes}, {chunk_size}"
        )
    kw = dict(
        chunk_size=int(chunk_size),
        seed=int(seed),
        alpha_range=tuple(map(float, alpha_range)),
        betas=tuple(map(float, betas)),
        merge_prob=float(merge_prob),
        reward={k: float(v) for k, v in sorted((reward or PREDICTION_REWARD).items())},
        window_stride=int(window_stride),
        draws=int(draws),
        grid_size=int(grid_size),
    )
    key = hashlib.sha1(json.dumps({"v": _VERSION, **kw}, sort_keys=True).encode()).hexdigest()[:12]
    n_chunks = -(-int(n_scenes) // int(chunk_size))
    cdir = None if cache_dir is False else cache_directory(cache_dir)
    stems = [
        None if cdir is None else os.path.join(cdir, f"ix-{key}-c{c:04d}") for c in range(n_chunks)
    ]
    if cdir is not None:
        os.makedirs(cdir, exist_ok=True)
    parts, todo, cached = [None] * n_chunks, [], 0
    for c, stem in enumerate(stems):
        if stem is not None and os.path.exists(stem + "-arrays.npz"):
            try:
                parts[c] = _load_chunk(stem)
                cached += 1
                continue
            except Exception:  # a corrupt entry: regenerate
                pass
        todo.append(c)
    if todo:
        jobs = [(stems[c], c, kw) for c in todo]
        if client is not None:
            from dask.distributed import as_completed

            futs = client.map(_run_chunk, jobs, pure=False)
            chunk_of = {f.key: c for f, c in zip(futs, todo, strict=True)}
            it = ((chunk_of[f.key], d) for f, d in as_completed(futs, with_results=True))
        else:
            it = ((c, _run_chunk(j)) for c, j in zip(todo, jobs, strict=True))
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(it, total=len(todo), desc="interaction chunks", unit="chunk")
        for c, d in it:
            parts[c] = d
    cl = (
        Clips.concat([p["clips"] for p in parts])
        if hasattr(Clips, "concat")
        else _concat([p["clips"] for p in parts])
    )
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in _ARRAYS}
    tim = np.stack([p["timings"] for p in parts])
    info = dict(
        kw,
        n_scenes=n_chunks * int(chunk_size),
        n_chunks=n_chunks,
        cached_chunks=cached,
        cache_key=key,
        cache_dir=cdir,
        sim_s=float(tim[:, 0].sum()),
        posterior_s=float(tim[:, 1].sum()),
    )
    return InteractionData(clips=cl, info=info, **arrays)


def _concat(parts):
    t = lambda name: torch.cat([getattr(p, name) for p in parts])  # noqa: E731
    a = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
    return Clips(
        target_history=t("target_history"),
        target_future=t("target_future"),
        ego_history=t("ego_history"),
        ego_future=t("ego_future"),
        neighbour_history=t("neighbour_history"),
        neighbour_mask=t("neighbour_mask"),
        recording=a("recording"),
        target_id=a("target_id"),
        ego_id=a("ego_id"),
        start_frame=a("start_frame"),
        t0=a("t0"),
        dt=parts[0].dt,
        report={"generated": int(sum(len(p) for p in parts))},
    )
