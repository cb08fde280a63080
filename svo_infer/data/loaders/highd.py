"""HighD (Krajewski et al. 2018) recordings: ``NN_tracks.csv`` + ``NN_tracksMeta.csv`` +
``NN_recordingMeta.csv``.

Source conventions: metres, m/s, m/s^2; ``frameRate`` from the recording meta (25 Hz);
``x, y`` are the upper-left corner of the bounding box in image axes (x to the right, y
DOWN); ``width`` is the box extent along x (the vehicle's length) and ``height`` along y (its
width). Vehicles with ``drivingDirection == 1`` (upper half of the image) drive toward −x,
``drivingDirection == 2`` toward +x. Neighbour ids (``precedingId``, ``leftFollowingId``, ...)
are relative to each driver's own direction and are kept as they are; ``laneId`` is kept.

Canonical conversion, with ``xc = x + width/2`` and ``yc = y + height/2`` (box centre)::

    direction 2:  x =  xc,  y = -yc,  vx =  xVelocity,  vy = -yVelocity  (ax, ay likewise)
    direction 1:  x = -xc,  y =  yc,  vx = -xVelocity,  vy =  yVelocity  (ax, ay likewise)

so every track drives toward +x and y is positive to the driver's left.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.data.schema import DataError, finalize_tracks, validate_tracks

__all__ = [
    "read_highd",
    "write_highd",
    "HIGHD_TRACK_COLUMNS",
    "HIGHD_META_COLUMNS",
    "HIGHD_RECORDING_COLUMNS",
]

HIGHD_TRACK_COLUMNS = (
    "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,"
    "backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,"
    "leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId"
).split(",")
HIGHD_META_COLUMNS = (
    "id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,traveledDistance,"
    "minXVelocity,maxXVelocity,meanXVelocity,minDHW,minTHW,minTTC,numLaneChanges"
).split(",")
HIGHD_RECORDING_COLUMNS = (
    "id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,totalDrivenDistance,"
    "totalDrivenTime,numVehicles,numCars,numTrucks,upperLaneMarkings,lowerLaneMarkings"
).split(",")
_REQUIRED = [
    "frame",
    "id",
    "x",
    "y",
    "width",
    "height",
    "xVelocity",
    "yVelocity",
    "xAcceleration",
    "yAcceleration",
    "laneId",
]
_NEIGHBOURS = {
    "precedingId": "preceding_id",
    "followingId": "following_id",
    "leftPrecedingId": "left_preceding_id",
    "leftAlongsideId": "left_alongside_id",
    "leftFollowingId": "left_following_id",
    "rightPrecedingId": "right_preceding_id",
    "rightAlongsideId": "right_alongside_id",
    "rightFollowingId": "right_following_id",
}


def _meta_paths(tracks_csv: Path):
    name = tracks_csv.name
    if not name.endswith("_tracks.csv"):
        raise DataError(f"{tracks_csv}: a HighD tracks file is named NN_tracks.csv")
    prefix = name[: -len("_tracks.csv")]
    return tracks_csv.with_name(f"{prefix}_tracksMeta.csv"), tracks_csv.with_name(
        f"{prefix}_recordingMeta.csv"
    )


def read_highd(tracks_csv) -> pd.DataFrame:
    """Read one HighD recording from its ``NN_tracks.csv``; the two meta files must lie beside it.

    Returns the canonical track table (``recording`` = ``NN``, the file prefix) at the
    recording's ``frameRate`` (see the module docstring for the axis conversion).
    """
    path = Path(tracks_csv)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    meta_path, rec_path = _meta_paths(path)
    for p, what in (
        (meta_path, "tracksMeta (drivingDirection per vehicle)"),
        (rec_path, "recordingMeta (frameRate)"),
    ):
        if not p.exists():
            raise DataError(
                f"{path}: HighD needs {p.name} beside it for the {what}; not found at {p}"
            )
    src = str(path)
    raw = pd.read_csv(path)
    validate_tracks(
        raw,
        src,
        required=_REQUIRED,
        vehicle_col="id",
        frame_col="frame",
        group_cols=(),
        lines=np.arange(len(raw)) + 2,
    )
    meta = pd.read_csv(meta_path)
    validate_tracks(
        meta.assign(_f=0),
        str(meta_path),
        required=["id", "drivingDirection"],
        vehicle_col="id",
        frame_col="_f",
        group_cols=(),
        lines=np.arange(len(meta)) + 2,
    )
    rec = pd.read_csv(rec_path)
    if "frameRate" not in rec.columns or len(rec) == 0:
        raise DataError(
            f"{rec_path}: missing column 'frameRate' (found columns: {', '.join(rec.columns)})"
        )
    fr = float(rec["frameRate"].iloc[0])
    if not np.isfinite(fr) or fr <= 0:
        raise DataError(f"{rec_path}, line 2, column 'frameRate': invalid frame rate {fr}")
    direction = raw["id"].map(meta.set_index("id")["drivingDirection"])
    if direction.isna().any():
        pos = int(np.flatnonzero(direction.isna().to_numpy())[0])
        raise DataError(
            f"{src}, line {pos + 2}, column 'id': vehicle {raw['id'].iloc[pos]} has no row in {meta_path.name}"
        )
    d = direction.to_numpy(dtype=np.int64)
    bad = np.flatnonzero((d != 1) & (d != 2))
    if len(bad):
        raise DataError(
            f"{meta_path}: column 'drivingDirection' must be 1 or 2; vehicle {raw['id'].iloc[bad[0]]} has {d[bad[0]]}"
        )
    s_x = np.where(d == 1, -1.0, 1.0)  # mirror direction 1
    s_y = -s_x  # y = -yc for direction 2, +yc for direction 1
    xc = raw["x"].to_numpy(np.float64) + 0.5 * raw["width"].to_numpy(np.float64)
    yc = raw["y"].to_numpy(np.float64) + 0.5 * raw["height"].to_numpy(np.float64)
    recording = (
        rec_path.name.split("_")[0] if "id" not in rec.columns else f"{int(rec['id'].iloc[0]):02d}"
    )
    df = pd.DataFrame(
        {
            "recording": recording,
            "vehicle_id": raw["id"].to_numpy(np.int64),
            "frame": raw["frame"].to_numpy(np.int64),
            "t": raw["frame"].to_numpy(np.float64) / fr,
            "x": s_x * xc,
            "y": s_y * yc,
            "vx": s_x * raw["xVelocity"].to_numpy(np.float64),
            "vy": s_y * raw["yVelocity"].to_numpy(np.float64),
            "ax": s_x * raw["xAcceleration"].to_numpy(np.float64),
            "ay": s_y * raw["yAcceleration"].to_numpy(np.float64),
            "length": raw["width"].to_numpy(np.float64),
            "width": raw["height"].to_numpy(np.float64),
            "lane_id": raw["laneId"].to_numpy(np.int64),
        }
    )
    df["speed"] = np.hypot(df["vx"], df["vy"])
    for a, b in _NEIGHBOURS.items():
        df[b] = raw[a].to_numpy(np.int64) if a in raw.columns else 0
    return finalize_tracks(df, source=src, fmt="highd", frame_rate=fr, dropped={})


def write_highd(
    tracks: pd.DataFrame,
    directory,
    recording_id: int = 1,
    driving_direction=2,
    *,
    location_id: int = 1,
    speed_limit: float = -1.0,
    upper_lane_markings: str = "",
    lower_lane_markings: str = "",
) -> Path:
    """Write a canonical table (one recording) as the three HighD files; returns the tracks path.

    ``driving_direction``: 1 or 2 for every vehicle, or a mapping / Series vehicle_id ->
    direction. The inverse of :func:`read_highd`: direction 2 writes ``xc = x``, ``yc = -y``;
    direction 1 writes ``xc = -x``, ``yc = y`` (and velocities/accelerations likewise), then
    the box corner ``x = xc - length/2``, ``y = yc - width/2``. ``dhw`` (front-to-front),
    ``thw``, ``ttc`` and ``precedingXVelocity`` come from ``preceding_id`` (0 when none);
    ``frontSightDistance``/``backSightDistance`` are 0. Frame numbers are written as they are.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    t = tracks.sort_values(["vehicle_id", "frame"]).reset_index(drop=True)
    if t["recording"].nunique() > 1:
        raise ValueError("write_highd: write one recording at a time")
    fr = float(tracks.attrs.get("frame_rate", 25.0))
    if isinstance(driving_direction, (int, np.integer)):
        d = np.full(len(t), int(driving_direction))
    else:
        d = t["vehicle_id"].map(pd.Series(driving_direction)).to_numpy(dtype=np.int64)
    s_x = np.where(d == 1, -1.0, 1.0)
    s_y = -s_x
    xc = s_x * t["x"].to_numpy()
    yc = s_y * t["y"].to_numpy()
    L = t["length"].to_numpy()
    W = t["width"].to_numpy()
    # headway to the preceding vehicle
    key = t[["frame", "preceding_id"]].rename(columns={"preceding_id": "vehicle_id"})
    m = key.merge(t[["frame", "vehicle_id", "x", "vx"]], on=["frame", "vehicle_id"], how="left")
    dhw = np.where(np.isfinite(m["x"].to_numpy()), m["x"].to_numpy() - t["x"].to_numpy(), 0.0)
    vx = t["vx"].to_numpy()
    thw = np.where((dhw > 0) & (vx > 0.01), dhw / np.maximum(vx, 1e-9), 0.0)
    closing = vx - np.nan_to_num(m["vx"].to_numpy(), nan=0.0)
    ttc = np.where((dhw > 0) & (closing > 0.01), dhw / np.maximum(closing, 1e-9), 0.0)
    pvx = np.where(np.isfinite(m["vx"].to_numpy()), s_x * np.nan_to_num(m["vx"].to_numpy()), 0.0)
    out = pd.DataFrame(
        {
            "frame": t["frame"].to_numpy(),
            "id": t["vehicle_id"].to_numpy(),
            "x": xc - 0.5 * L,
            "y": yc - 0.5 * W,
            "width": L,
            "height": W,
            "xVelocity": s_x * vx,
            "yVelocity": s_y * t["vy"].to_numpy(),
            "xAcceleration": s_x * t["ax"].to_numpy(),
            "yAcceleration": s_y * t["ay"].to_numpy(),
            "frontSightDistance": 0.0,
            "backSightDistance": 0.0,
            "dhw": dhw,
            "thw": thw,
            "ttc": ttc,
            "precedingXVelocity": pvx,
        }
    )
    for a, b in _NEIGHBOURS.items():
        out[a] = t[b].to_numpy()
    out["laneId"] = t["lane_id"].to_numpy()
    out = out[HIGHD_TRACK_COLUMNS]
    prefix = f"{int(recording_id):02d}"
    tracks_path = directory / f"{prefix}_tracks.csv"
    out.to_csv(tracks_path, index=False, float_format="%.6f")

    g = out.assign(_d=d, _x=t["x"].to_numpy(), _vx=vx, _lane=t["lane_id"].to_numpy()).groupby(
        "id", sort=True
    )
    first = g.first()
    dist = g["_x"].max() - g["_x"].min()
    pos = lambda s: s.where(s > 0)  # noqa: E731
    lane_changes = g["_lane"].apply(lambda s: int((s.diff().fillna(0) != 0).sum()))
    meta = pd.DataFrame(
        {
            "id": first.index.to_numpy(),
            "width": first["width"].to_numpy(),
            "height": first["height"].to_numpy(),
            "initialFrame": g["frame"].min().to_numpy(),
            "finalFrame": g["frame"].max().to_numpy(),
            "numFrames": g["frame"].size().to_numpy(),
            "class": np.where(first["width"].to_numpy() > 6.0, "Truck", "Car"),
            "drivingDirection": first["_d"].to_numpy(),
            "traveledDistance": dist.to_numpy(),
            "minXVelocity": g["_vx"].min().to_numpy(),
            "maxXVelocity": g["_vx"].max().to_numpy(),
            "meanXVelocity": g["_vx"].mean().to_numpy(),
            "minDHW": pos(out["dhw"])
            .groupby(out["id"])
            .min()
            .reindex(first.index)
            .fillna(-1)
            .to_numpy(),
            "minTHW": pos(out["thw"])
            .groupby(out["id"])
            .min()
            .reindex(first.index)
            .fillna(-1)
            .to_numpy(),
            "minTTC": pos(out["ttc"])
            .groupby(out["id"])
            .min()
            .reindex(first.index)
            .fillna(-1)
            .to_numpy(),
            "numLaneChanges": lane_changes.to_numpy(),
        }
    )[HIGHD_META_COLUMNS]
    meta.to_csv(directory / f"{prefix}_tracksMeta.csv", index=False, float_format="%.6f")
    n_frames = int(out["frame"].max() - out["frame"].min() + 1) if len(out) else 0
    recmeta = pd.DataFrame(
        [
            {
                "id": int(recording_id),
                "frameRate": int(round(fr)) if float(fr).is_integer() else fr,
                "locationId": location_id,
                "speedLimit": speed_limit,
                "month": "09.2017",
                "weekDay": "Tue",
                "startTime": "08:00",
                "duration": n_frames / fr,
                "totalDrivenDistance": float(dist.sum()),
                "totalDrivenTime": len(out) / fr,
                "numVehicles": len(meta),
                "numCars": int((meta["class"] == "Car").sum()),
                "numTrucks": int((meta["class"] == "Truck").sum()),
                "upperLaneMarkings": upper_lane_markings,
                "lowerLaneMarkings": lower_lane_markings,
            }
        ]
    )[HIGHD_RECORDING_COLUMNS]
    recmeta.to_csv(directory / f"{prefix}_recordingMeta.csv", index=False)
    return tracks_path
