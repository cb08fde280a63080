"""Prediction clips with SVO posteriors from any recording the ``svo_infer`` loaders read.

:func:`clips_from_recordings` reads each file with :func:`svo_infer.data.read_tracks` (NGSIM,
HighD, INTERACTION, CommonRoad, ``.mat``), resamples to 5 Hz, cuts clips (15 + 25 frames,
:func:`svo_infer.data.clips`), and estimates each clip target's SVO posterior from its track
**up to the clip's origin** — windows of 15 frames every ``window_stride`` frames combined by
:func:`svo_infer.track_windows` (``update="exact"``), the latest window ending at or before
the origin — so the posterior uses the driver's behaviour before the clip as well as its
history (the design of :mod:`svo_infer.sim.interactions`). Used by
``svo-infer predict train --data FILE...``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RecordingClips", "clips_from_recordings"]


@dataclass
class RecordingClips:
    """Clips and per-clip α posterior draws (N, S) [rad], mean and sd; ``report`` counts."""

    clips: object
    draws: np.ndarray
    post_mean: np.ndarray
    post_sd: np.ndarray
    report: dict

    def __len__(self):
        return len(self.clips)

    def __getitem__(self, idx):
        idx = np.arange(len(self))[idx] if not isinstance(idx, np.ndarray) else idx
        return RecordingClips(
            self.clips[idx],
            self.draws[idx],
            self.post_mean[idx],
            self.post_sd[idx],
            dict(self.report),
        )


def clips_from_recordings(
    paths,
    *,
    likelihood=None,
    reward=None,
    stride: int = 5,
    window_stride: int = 5,
    draws: int = 100,
    grid_size: int = 256,
    max_neighbours: int = 4,
    seed: int = 0,
    progress: bool = False,
) -> RecordingClips:
    """Clips of every target in ``paths`` with SVO posteriors (module docstring).

    Parameters
    ----------
    paths : path or list of paths
        Recordings in any format :func:`svo_infer.data.read_tracks` detects.
    likelihood : svo_infer.LikelihoodSpec, optional
        Default: ``LikelihoodSpec(reward=reward)``.
    reward : svo_infer.RewardModel, optional
    stride : int, default 5
        Clip stride [frames at 5 Hz].
    window_stride : int, default 5
        Stride of the estimation windows [frames at 5 Hz].
    draws, grid_size : posterior draws per clip, grid points.
    max_neighbours : neighbours per clip.
    seed, progress : as :func:`svo_infer.estimate`.

    Raises
    ------
    ValueError
        No clip could be cut from the recordings.
    """
    import svo_infer
    from svo_infer import Clips, read_tracks, resample
    from svo_infer import clips as make_clips
    from svo_infer import windows as make_windows

    if isinstance(paths, (str, bytes)) or not hasattr(paths, "__iter__"):
        paths = [paths]
    spec = likelihood or svo_infer.LikelihoodSpec(reward=reward or svo_infer.RewardModel())
    sampler = svo_infer.Grid(size=int(grid_size), num_chains=1, num_samples=int(draws))
    parts, d_all, m_all, s_all, report = [], [], [], [], {"files": 0, "clips": 0}
    for path in paths:
        t5 = resample(read_tracks(str(path)), 5)
        cl = make_clips(t5, stride=int(stride), max_neighbours=int(max_neighbours))
        if len(cl) == 0:
            continue
        ids = list(dict.fromkeys(zip(map(str, cl.recording), map(int, cl.target_id), strict=True)))
        wins = make_windows(t5, vehicle_id=ids, length=15, stride=int(window_stride))
        res = svo_infer.track_windows(
            wins, update="exact", likelihood=spec, sampler=sampler, seed=seed, progress=progress
        )
        tab = res.table.reset_index(drop=True)
        dr = np.asarray(res.posterior.draws, np.float64)
        dr = dr.reshape(-1, dr.shape[-1]).T
        # the latest window of the same vehicle ending at or before each clip's origin
        by = {}
        for i, (r, v, t) in enumerate(
            zip(tab["recording"], tab["vehicle_id"], tab["t_end"], strict=True)
        ):
            by.setdefault((str(r), int(v)), []).append((float(t), i))
        rows, keep = [], []
        for j, (r, v, t0) in enumerate(zip(cl.recording, cl.target_id, cl.t0, strict=True)):
            cand = [i for t, i in by.get((str(r), int(v)), []) if t <= float(t0) + 1e-6]
            if cand:
                rows.append(cand[-1])
                keep.append(j)
        if not keep:
            continue
        keep = np.asarray(keep)
        rows = np.asarray(rows)
        parts.append(cl[keep])
        d_all.append(dr[rows])
        m_all.append(tab["mean"].to_numpy(np.float64)[rows])
        s_all.append(tab["sd"].to_numpy(np.float64)[rows])
        report["files"] += 1
        report["clips"] += len(keep)
    if not parts:
        raise ValueError(f"clips_from_recordings: no clip (15 + 25 frames with an ego) in {paths}")
    cl = Clips.concat(parts)
    return RecordingClips(
        cl, np.concatenate(d_all), np.concatenate(m_all), np.concatenate(s_all), report
    )
