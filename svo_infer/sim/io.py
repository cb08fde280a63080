"""Writing simulated scenarios in the datasets' own formats, plus the truth table."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from svo_infer.data.loaders.highd import write_highd
from svo_infer.data.loaders.ngsim import NGSIM_FRAME_RATE, write_ngsim
from svo_infer.data.resample import resample

__all__ = ["write_scenario", "FORMATS"]

FORMATS = ("ngsim-txt", "ngsim-csv", "highd")
HIGHD_FRAME_RATE = 25.0


def _at_rate(tracks: pd.DataFrame, hz: float) -> pd.DataFrame:
    """The table at ``hz``: as it is when already there, else :func:`svo_infer.data.resample`
    (linear interpolation of the float columns onto ``t = k / hz``; the simulator's own output
    at the target rate is exact, so generate at the rate you write when accuracy matters)."""
    if abs(float(tracks.attrs["frame_rate"]) - hz) < 1e-9:
        return tracks
    out = resample(tracks, hz)
    out["frame"] = (out["t"] * hz).round().astype("int64")
    return out


def write_scenario(
    tracks: pd.DataFrame,
    truth: pd.DataFrame,
    directory,
    formats=FORMATS,
    *,
    name: str | None = None,
    recording_id: int = 1,
) -> dict:
    """Write a simulated scenario; returns ``{format: path}`` (and ``"truth"``).

    * ``"ngsim-txt"`` / ``"ngsim-csv"``: ``<name>.txt`` / ``<name>.csv`` at 10 Hz in feet by
      :func:`svo_infer.data.write_ngsim` (``name`` defaults to ``ngsim_<recording>``);
    * ``"highd"``: ``NN_tracks.csv``, ``NN_tracksMeta.csv``, ``NN_recordingMeta.csv``
      (``NN`` = ``recording_id``) at 25 Hz by :func:`svo_infer.data.write_highd`, every vehicle
      with ``drivingDirection`` 2 (toward +x);
    * ``truth.csv``: the truth table as given (``vehicle_id, t, frame, alpha, ...``; join on
      ``vehicle_id`` and ``t`` — frame numbers differ between the 10 and 25 Hz files);
    * ``reward.json``: the drivers' reward model (``tracks.attrs["reward"]``, when present),
      to pass to the estimator (``reward=RewardModel.load(...)``, ``--reward``).

    A table at another rate is brought to each format's rate by :func:`_at_rate`.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    unknown = set(formats) - set(FORMATS)
    if unknown:
        raise ValueError(f"write_scenario: unknown format(s) {sorted(unknown)}; known: {FORMATS}")
    rec = str(tracks["recording"].iloc[0])
    name = name or f"ngsim_{rec}"
    out: dict = {}
    if "ngsim-txt" in formats or "ngsim-csv" in formats:
        t10 = _at_rate(tracks, NGSIM_FRAME_RATE)
        if "ngsim-txt" in formats:
            out["ngsim-txt"] = write_ngsim(t10, directory / f"{name}.txt", fmt="txt")
        if "ngsim-csv" in formats:
            out["ngsim-csv"] = write_ngsim(t10, directory / f"{name}.csv", fmt="csv")
    if "highd" in formats:
        t25 = _at_rate(tracks, HIGHD_FRAME_RATE)
        out["highd"] = write_highd(t25, directory, recording_id=recording_id, driving_direction=2)
    truth_path = directory / "truth.csv"
    truth.to_csv(truth_path, index=False, float_format="%.6f")
    out["truth"] = truth_path
    if tracks.attrs.get("reward") is not None:
        from svo_infer.model.reward import RewardModel

        out["reward"] = directory / "reward.json"
        RewardModel.from_dict(tracks.attrs["reward"]).save(out["reward"])
    return out
