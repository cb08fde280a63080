"""Resampling of canonical track tables (e.g. NGSIM 10 Hz or HighD 25 Hz to 5 Hz)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from svo_infer.data.schema import CANONICAL_COLUMNS, FLOAT_COLUMNS, NEIGHBOUR_COLUMNS, DataError

__all__ = ["resample", "segment_ids", "band_limited"]

_SMOOTH = ["x", "y", "vx", "vy", "ax", "ay", "speed"]
#: A loader's cubic Savitzky-Golay over ``smooth_s`` seconds has its -3 dB point near
#: ``1 / smooth_s`` Hz (0.99 Hz at 1.0 s, 0.51 Hz at 2.1 s; gain <= 0.18 above 2.5 Hz at 1.0 s):
#: with ``smooth_s >= _BAND_LIMITED_SAMPLES / hz`` that is at most half the new Nyquist
#: frequency, and the anti-alias filter has nothing left to remove.
_BAND_LIMITED_SAMPLES = 4.0


def segment_ids(tracks: pd.DataFrame, frame_rate: float | None = None) -> np.ndarray:
    """Id of the contiguous segment of each row: a new segment starts at a new recording or
    vehicle, or where the time step between consecutive rows is not one sample
    (``round(t * frame_rate)`` does not increase by exactly 1)."""
    fr = float(frame_rate if frame_rate is not None else tracks.attrs["frame_rate"])
    k = np.rint(tracks["t"].to_numpy() * fr).astype(np.int64)
    veh = tracks["vehicle_id"].to_numpy()
    rec = tracks["recording"].to_numpy()
    n = len(tracks)
    if n == 0:
        return np.zeros(0, np.int64)
    new = np.r_[True, (veh[1:] != veh[:-1]) | (rec[1:] != rec[:-1]) | (np.diff(k) != 1)]
    return np.cumsum(new) - 1


def _centred_mean(values: np.ndarray, seg: np.ndarray, half: int) -> np.ndarray:
    """Centred moving average of width 2*half+1 within each segment; near a segment's ends
    the window shrinks symmetrically (so a linear signal is unchanged)."""
    n = len(seg)
    starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
    lens = np.diff(np.r_[starts, n])
    s0 = np.repeat(starts, lens)
    i = np.arange(n) - s0
    m = np.repeat(lens, lens)
    h = np.minimum.reduce([np.full(n, half), i, m - 1 - i])
    g = np.arange(n)
    cs = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    return (cs[g + h + 1] - cs[g - h]) / (2 * h + 1)[:, None]


def band_limited(attrs: dict, hz: float) -> str | None:
    """Why a table with these ``attrs`` needs no anti-alias filter before it is thinned to
    ``hz`` [Hz], or None when it does.

    * a simulator's table (``format == "sim"``) whose new sample interval is a whole number of
      simulation steps ``sim_dt``: its frames are the exact motion between knots (piecewise
      constant actions), so the thinned frames are the knots themselves, and a moving
      average would mix each action with its neighbours (serially dependent recovered
      actions: lag-1 autocorrelation 0.2-0.4 on ``sim.merge`` at 10 -> 5 Hz);
    * a loader's table smoothed over ``smooth_s`` >= ``_BAND_LIMITED_SAMPLES / hz`` seconds
      (the NGSIM, CommonRoad and INTERACTION loaders: 2.1 s, 1.0 s, 1.0 s): already band
      limited to half the new Nyquist frequency or less.
    """
    hz = float(hz)
    if attrs.get("format") == "sim" and attrs.get("sim_dt"):
        steps = 1.0 / (hz * float(attrs["sim_dt"]))
        if steps >= 1 - 1e-9 and abs(steps - round(steps)) < 1e-6:
            return f"simulator's exact motion, new samples on its {float(attrs['sim_dt']):g} s knots"
    smooth = attrs.get("smooth_s")
    if smooth is not None and float(smooth) >= _BAND_LIMITED_SAMPLES / hz - 1e-9:
        return f"already smoothed over {float(smooth):g} s by its loader"
    return None


def resample(tracks: pd.DataFrame, hz: float = 5, antialias: bool | str = "auto") -> pd.DataFrame:
    """Resample a canonical table to ``hz`` [Hz]; sets ``attrs["frame_rate"] = hz``.

    * Integer ratio ``r = frame_rate / hz`` (25 -> 5: r = 5; 10 -> 5: r = 2): anti-alias
      ``x, y, vx, vy, ax, ay, speed`` with a centred moving average of ``r`` samples (``r + 1``
      when r is even, to stay centred; symmetric shrinking window at segment ends, so linear
      motion is unchanged), then keep the rows with ``frame % r == 0`` — the original frame
      numbers are kept and all vehicles stay on the same instants. ``t`` is unchanged.
    * ``antialias``: True, False, or ``"auto"`` (default): filter unless :func:`band_limited`
      says the table needs none (a simulator's exact motion; a loader's smoothed positions).
      What was done is recorded in ``attrs["antialias"]`` (``applied``, ``reason``).
    * Otherwise: linear interpolation of the float columns onto the grid ``t = k / hz``
      inside each segment (after the same anti-alias when downsampling, with
      ``round(ratio)`` samples); ids and ``lane_id`` from the nearest original sample;
      ``frame`` becomes ``k`` (so ``t = frame / hz``).

    Gaps (missing frames) split a track into segments; nothing is interpolated across a gap.
    ``attrs["source_frame_rate"]`` keeps the original rate; ``attrs["frame_step"]`` the step
    of ``frame`` between consecutive samples (``r`` or 1). Segments too short to hold a
    grid point (non-integer case) are counted in ``attrs["dropped"]``.
    """
    if "frame_rate" not in tracks.attrs:
        raise DataError(
            "resample: tracks.attrs['frame_rate'] is not set (read the table with a loader)"
        )
    fr = float(tracks.attrs["frame_rate"])
    hz = float(hz)
    if hz <= 0:
        raise ValueError(f"resample: hz must be positive, got {hz}")
    attrs = dict(tracks.attrs)
    attrs["dropped"] = dict(attrs.get("dropped", {}))
    attrs.setdefault("source_frame_rate", fr)
    step0 = int(attrs.get("frame_step", 1))
    if antialias == "auto":
        why = band_limited(attrs, hz)
        smooth = why is None
        why = why or "a moving average of the new sample interval before thinning"
    elif isinstance(antialias, bool):
        smooth, why = antialias, f"antialias={antialias}"
    else:
        raise ValueError(f"resample: antialias must be True, False or 'auto', got {antialias!r}")
    if abs(fr - hz) < 1e-9:
        out = tracks.copy()
        out.attrs = attrs
        return out
    df = tracks.reset_index(drop=True)
    seg = segment_ids(df, fr)
    ratio = fr / hz
    r = int(round(ratio))
    vals = df[_SMOOTH].to_numpy(np.float64)
    if ratio > 1:
        attrs["antialias"] = {"applied": bool(smooth), "reason": why}
    if abs(ratio - r) < 1e-9:
        out = df.copy()
        if smooth:
            out[_SMOOTH] = _centred_mean(vals, seg, r // 2)
        keep = (df["frame"].to_numpy() // step0) % r == 0
        out = out[keep].reset_index(drop=True)
        attrs["frame_step"] = step0 * r
    else:
        if ratio > 1 and smooth:
            vals = _centred_mean(vals, seg, r // 2)
        work = df.copy()
        work[_SMOOTH] = vals
        pieces = []
        t_all = work["t"].to_numpy()
        starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
        bounds = np.r_[starts, len(work)]
        short = 0
        for a, b in zip(bounds[:-1], bounds[1:], strict=False):
            t = t_all[a:b]
            k = np.arange(np.ceil(t[0] * hz - 1e-9), np.floor(t[-1] * hz + 1e-9) + 1).astype(
                np.int64
            )
            if len(k) == 0:
                short += b - a
                continue
            tk = k / hz
            piece = {
                "recording": work["recording"].iloc[a],
                "vehicle_id": work["vehicle_id"].iloc[a],
                "frame": k,
                "t": tk,
            }
            for c in FLOAT_COLUMNS:
                if c != "t":
                    piece[c] = np.interp(tk, t, work[c].to_numpy()[a:b])
            nearest = a + np.clip(np.rint((tk - t[0]) * fr).astype(np.int64), 0, b - a - 1)
            for c in ["lane_id", *NEIGHBOUR_COLUMNS]:
                piece[c] = work[c].to_numpy()[nearest]
            pieces.append(pd.DataFrame(piece))
        out = pd.concat(pieces, ignore_index=True) if pieces else df.iloc[:0].copy()
        out = out[CANONICAL_COLUMNS]
        if short:
            attrs["dropped"]["rows_in_segments_shorter_than_one_resampling_step"] = int(short)
        attrs["frame_step"] = 1
        attrs["source_frame_rate"] = hz  # frames renumbered: t = frame / hz
    out.attrs = attrs
    out.attrs["frame_rate"] = hz
    return out
