"""Preprocessed NGSIM ``.mat`` files of conv-social-pooling (Deo & Trivedi 2018) and PiP
(Song et al. 2020): ``TrainSet.mat``, ``ValSet.mat``, ``TestSet.mat``.

Layout (from the public ``preprocess_data.m`` and ``utils.py`` of
``nachiket92/conv-social-pooling``; PiP reuses the same files):

``traj`` : (N, 47) float, one row per vehicle per frame (rows of the first 3 s and last
    0.1-0.2 s of each track are filtered out by the original script):

    ====  ===================================================================
    col   meaning (1-based as in MATLAB)
    ====  ===================================================================
    1     dataset id: 1-3 US-101 (07:50, 08:05, 08:20), 4-6 I-80 (16:00, 17:00, 17:15)
    2     vehicle id (NGSIM ``Vehicle_ID``)
    3     frame (NGSIM ``Frame_ID``, 10 Hz)
    4     local x [ft]: NGSIM ``Local_X``, lateral from the left road edge, increasing to
          the driver's right
    5     local y [ft]: NGSIM ``Local_Y``, longitudinal position of the front centre
    6     lane id (1 = leftmost; US-101 lanes >= 6 merged into 6)
    7     lateral maneuver: 1 keep lane, 2 left change, 3 right change (lane id within ±4 s)
    8     longitudinal maneuver: 1 normal, 2 braking (future/past mean speed < 0.8)
    9-47  ids of neighbours in a 13 × 3 grid (0 = empty): 9-21 left lane, 22-34 own lane,
          35-47 right lane; within a lane, cell ``1 + round((dY + 90) / 15)`` for a
          longitudinal offset dY in (-90, 90) ft (15 ft cells, cell 7 alongside)
    ====  ===================================================================

``tracks`` : cell array indexed ``{dsId, vehId}`` (``T[dsId-1][vehId-1]`` in Python), each a
    (3, n) array with rows frame, local x, local y [ft] (the full track of that vehicle in
    this split); empty cells for ids not present.

Reading: positions come from ``tracks`` (complete tracks), lane ids from ``traj`` (filled
from the nearest frame of the same vehicle where ``traj`` has no row; from the lateral
position, 3.7 m lanes, where the vehicle has no ``traj`` row at all; counted in
``attrs["filled"]``). The files hold no vehicle sizes: ``vehicle_length`` and
``vehicle_width`` (defaults 4.5 m × 1.8 m, documented) are used for all vehicles, and the
centre is ``x = 0.3048 * local_y - vehicle_length / 2``, ``y = -0.3048 * local_x``. Smoothing
and differentiation as in :mod:`svo_infer.data.loaders.ngsim`; neighbour ids from
:func:`svo_infer.data.neighbours.assign_neighbours` (not from the ±90 ft grid, which covers
only ``traj`` rows). ``recording`` is the NGSIM file name of the dataset id (or ``dsN``).

MATLAB v5 files are read with :func:`scipy.io.loadmat`, v7.3 (HDF5) with h5py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.data.loaders.ngsim import FT, ngsim_to_canonical
from svo_infer.data.schema import DataError

__all__ = ["read_csp_mat", "write_csp_mat", "CSP_DATASETS"]

CSP_DATASETS = {
    1: "us101-0750-0805",
    2: "us101-0805-0820",
    3: "us101-0820-0835",
    4: "i80-1600-1615",
    5: "i80-1700-1715",
    6: "i80-1715-1730",
}
_N_COLS = 8 + 39


def _is_hdf5(path: Path) -> bool:
    import h5py

    return h5py.is_hdf5(path)


def _load_v5(path):
    import scipy.io as sio

    try:
        m = sio.loadmat(path)
    except Exception as e:  # noqa: BLE001 - scipy raises several types
        raise DataError(f"{path}: cannot read as a MATLAB .mat file ({e})") from e
    for k in ("traj", "tracks"):
        if k not in m:
            found = [k for k in m if not k.startswith("__")]
            raise DataError(
                f"{path}: a conv-social-pooling .mat needs variable {k!r}; found {found}"
            )
    traj = np.asarray(m["traj"], dtype=np.float64)
    T = m["tracks"]
    cells = {}
    for i in range(T.shape[0]):
        for j in range(T.shape[1]):
            a = np.asarray(T[i, j])
            if a.size:
                cells[(i + 1, j + 1)] = a.astype(np.float64)
    return traj, cells


def _load_v73(path):
    import h5py

    with h5py.File(path, "r") as f:
        for k in ("traj", "tracks"):
            if k not in f:
                raise DataError(
                    f"{path}: a conv-social-pooling .mat needs variable {k!r}; found {list(f.keys())}"
                )
        traj = np.asarray(f["traj"][()], dtype=np.float64).T  # MATLAB column-major -> (N, 47)
        refs = f["tracks"][()]  # (maxVeh, nDs) of object references
        cells = {}
        for j in range(refs.shape[0]):
            for i in range(refs.shape[1]):
                ds = f[refs[j, i]]
                if ds.attrs.get("MATLAB_empty", 0) or ds.ndim != 2 or ds.size == 0:
                    continue
                cells[(i + 1, j + 1)] = np.asarray(ds[()], dtype=np.float64).T  # (3, n)
    return traj, cells


def read_csp_mat(
    path, *, vehicle_length: float = 4.5, vehicle_width: float = 1.8, smooth_s: float = 2.1
) -> pd.DataFrame:
    """Read a conv-social-pooling / PiP ``TrainSet/ValSet/TestSet.mat`` (v5 or v7.3).

    Returns the canonical track table at 10 Hz (see the module docstring for the layout,
    the axes and what is filled).
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    traj, cells = _load_v73(path) if _is_hdf5(path) else _load_v5(path)
    src = str(path)
    if traj.ndim != 2 or traj.shape[1] < 6:
        raise DataError(
            f"{src}: variable 'traj' must have at least 6 columns (dsId, vehId, frame, x, y, lane); found shape {traj.shape}"
        )
    if not cells:
        raise DataError(f"{src}: variable 'tracks' holds no vehicle track")
    for (ds, veh), a in cells.items():
        if a.shape[0] != 3:
            raise DataError(
                f"{src}: tracks{{{ds},{veh}}} must be 3 × n (frame; local x; local y); found {a.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(a).all(axis=0))
        if len(bad):
            row = ["frame", "local x", "local y"][
                int(np.flatnonzero(~np.isfinite(a[:, bad[0]]))[0])
            ]
            raise DataError(
                f"{src}: tracks{{{ds},{veh}}}, column {bad[0] + 1}, row {row!r}: NaN or infinite value"
            )
    keys = sorted(cells)
    ds_ids = np.concatenate([np.full(cells[k].shape[1], k[0]) for k in keys])
    veh = np.concatenate([np.full(cells[k].shape[1], k[1]) for k in keys])
    arr = np.concatenate([cells[k] for k in keys], axis=1)
    raw = pd.DataFrame(
        {
            "ds": ds_ids.astype(np.int64),
            "Vehicle_ID": veh.astype(np.int64),
            "Frame_ID": arr[0].astype(np.int64),
            "Local_X": arr[1],
            "Local_Y": arr[2],
        }
    )
    # lanes from traj
    tj = pd.DataFrame(
        {
            "ds": traj[:, 0].astype(np.int64),
            "Vehicle_ID": traj[:, 1].astype(np.int64),
            "Frame_ID": traj[:, 2].astype(np.int64),
            "Lane_ID": traj[:, 5],
        }
    ).drop_duplicates(["ds", "Vehicle_ID", "Frame_ID"])
    raw = raw.merge(tj, on=["ds", "Vehicle_ID", "Frame_ID"], how="left")
    filled = int(raw["Lane_ID"].isna().sum())
    raw = raw.sort_values(["ds", "Vehicle_ID", "Frame_ID"], kind="stable").reset_index(drop=True)
    g = raw.groupby(["ds", "Vehicle_ID"])["Lane_ID"]
    raw["Lane_ID"] = g.transform(lambda s: s.ffill().bfill())
    no_lane = raw["Lane_ID"].isna().to_numpy()
    raw.loc[no_lane, "Lane_ID"] = 1 + np.floor(raw.loc[no_lane, "Local_X"].to_numpy() * FT / 3.7)
    raw["Lane_ID"] = raw["Lane_ID"].astype(np.int64)
    raw["Location"] = [CSP_DATASETS.get(int(d), f"ds{int(d)}") for d in raw["ds"]]
    raw["v_Length"] = vehicle_length / FT
    raw["v_Width"] = vehicle_width / FT
    out = ngsim_to_canonical(raw, src, "csp-mat", smooth_s, path.stem)
    out.attrs["filled"] = {
        "lane_id_from_nearest_frame": filled - int(no_lane.sum()),
        "lane_id_from_lateral_position": int(no_lane.sum()),
    }
    out.attrs["vehicle_size_assumed"] = (vehicle_length, vehicle_width)
    return out


def _maneuvers_and_grid(df):
    """traj columns 7-47 from a table with ds, veh, frame, X, Y, lane (sorted by ds, veh, frame)."""
    n = len(df)
    key = df["ds"].to_numpy() * 10**7 + df["veh"].to_numpy()
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    seg_len = np.diff(np.r_[starts, n])
    s0 = np.repeat(starts, seg_len)
    s1 = np.repeat(starts + seg_len - 1, seg_len)
    i = np.arange(n)
    lane = df["lane"].to_numpy()
    Y = df["Y"].to_numpy()
    ub = np.minimum(s1, i + 40)
    lb = np.maximum(s0, i - 40)
    lat = np.ones(n)
    right = (lane[ub] > lane) | (lane > lane[lb])
    left = (lane[ub] < lane) | (lane < lane[lb])
    lat[left & ~right] = 2
    lat[right] = 3
    ub = np.minimum(s1, i + 50)
    lb = np.maximum(s0, i - 30)
    with np.errstate(divide="ignore", invalid="ignore"):
        v_hist = (Y - Y[lb]) / (i - lb)
        v_fut = (Y[ub] - Y) / (ub - i)
        lon = np.where((ub == i) | (lb == i), 1.0, np.where(v_fut / v_hist < 0.8, 2.0, 1.0))
    grid = np.zeros((n, 39))
    base = pd.DataFrame({"ds": df["ds"].to_numpy(), "frame": df["frame"].to_numpy(), "row": i})
    other = pd.DataFrame(
        {
            "ds": df["ds"].to_numpy(),
            "frame": df["frame"].to_numpy(),
            "oveh": df["veh"].to_numpy(),
            "olane": lane,
            "oY": Y,
        }
    )
    m = base.merge(other, on=["ds", "frame"])
    r = m["row"].to_numpy()
    dl = m["olane"].to_numpy() - lane[r]
    dy = m["oY"].to_numpy() - Y[r]
    ok = (np.abs(dl) <= 1) & (np.abs(dy) < 90) & ~((dl == 0) & (dy == 0))
    cell = (1 + np.floor((dy + 90) / 15 + 0.5)).astype(int) + 13 * (dl + 1)  # 1-based within 39
    grid[r[ok], cell[ok] - 1] = m["oveh"].to_numpy()[ok]
    return lat, lon, grid


def write_csp_mat(
    tracks: pd.DataFrame, path, version: str = "5", filter_edges: bool = True
) -> Path:
    """Write a canonical table in the conv-social-pooling layout (``traj`` and ``tracks``).

    ``recording`` names in :data:`CSP_DATASETS` (or ``dsN``) keep their dataset id; others
    are numbered from the next free id in order. Positions are written as NGSIM feet
    (``local_y = (x + length/2) / 0.3048``, ``local_x = -y / 0.3048``). Maneuver labels and
    the 13 × 3 grid follow the original script's rules; ``filter_edges`` drops the ``traj``
    rows of the first 30 and the last frame(s) of each track as the original does (``tracks``
    keeps the full tracks). ``version``: ``"5"`` (scipy.io.savemat) or ``"7.3"`` (HDF5 with
    the MATLAB user block, written with h5py).
    """
    path = Path(path)
    inverse = {v: k for k, v in CSP_DATASETS.items()}
    names = list(dict.fromkeys(tracks["recording"].astype(str)))
    ids = {}
    nxt = 1 + max(
        [inverse.get(n, 0) for n in names]
        + [int(n[2:]) for n in names if n.startswith("ds") and n[2:].isdigit()]
        + [0]
    )
    for n in names:
        if n in inverse:
            ids[n] = inverse[n]
        elif n.startswith("ds") and n[2:].isdigit():
            ids[n] = int(n[2:])
        else:
            ids[n] = nxt
            nxt += 1
    t = tracks.assign(ds=tracks["recording"].astype(str).map(ids)).sort_values(
        ["ds", "vehicle_id", "frame"]
    )
    df = pd.DataFrame(
        {
            "ds": t["ds"].to_numpy(np.int64),
            "veh": t["vehicle_id"].to_numpy(np.int64),
            "frame": t["frame"].to_numpy(np.int64),
            "X": -t["y"].to_numpy() / FT,
            "Y": (t["x"] + 0.5 * t["length"]).to_numpy() / FT,
            "lane": t["lane_id"].to_numpy(np.int64),
        }
    ).reset_index(drop=True)
    lat, lon, grid = _maneuvers_and_grid(df)
    traj = np.column_stack(
        [df[["ds", "veh", "frame", "X", "Y", "lane"]].to_numpy(np.float64), lat, lon, grid]
    )
    n_ds = int(df["ds"].max())
    n_veh = int(df["veh"].max())
    cells = np.empty((n_ds, n_veh), dtype=object)
    for i in range(n_ds):
        for j in range(n_veh):
            cells[i, j] = np.zeros((0, 0))
    keep = np.ones(len(df), bool)
    for (d, v), g in df.groupby(["ds", "veh"]):
        cells[d - 1, v - 1] = g[["frame", "X", "Y"]].to_numpy(np.float64).T
        if filter_edges:
            fr = g["frame"].to_numpy()
            lo = fr[30] if len(fr) > 30 else np.inf
            keep[g.index.to_numpy()] = (fr >= lo) & (fr[-1] > fr + 1)
    traj = traj[keep]
    path.parent.mkdir(parents=True, exist_ok=True)
    if str(version) == "5":
        import scipy.io as sio

        sio.savemat(path, {"traj": traj, "tracks": cells}, do_compression=True)
    elif str(version) == "7.3":
        _save_v73(path, traj, cells)
    else:
        raise ValueError(f"write_csp_mat: version must be '5' or '7.3', got {version!r}")
    return path


def _save_v73(path, traj, cells):
    import h5py

    with h5py.File(path, "w", userblock_size=512) as f:
        f.create_dataset("traj", data=traj.T)
        f["traj"].attrs["MATLAB_class"] = np.bytes_("double")
        refs_group = f.create_group("#refs#")
        refs = np.empty((cells.shape[1], cells.shape[0]), dtype=h5py.ref_dtype)
        k = 0
        for i in range(cells.shape[0]):
            for j in range(cells.shape[1]):
                a = cells[i, j]
                if a.size:
                    ds = refs_group.create_dataset(f"r{k}", data=a.T)
                    ds.attrs["MATLAB_class"] = np.bytes_("double")
                else:
                    ds = refs_group.create_dataset(f"r{k}", data=np.zeros(2, dtype=np.uint64))
                    ds.attrs["MATLAB_class"] = np.bytes_("double")
                    ds.attrs["MATLAB_empty"] = np.uint8(1)
                refs[j, i] = ds.ref
                k += 1
        t = f.create_dataset("tracks", data=refs, dtype=h5py.ref_dtype)
        t.attrs["MATLAB_class"] = np.bytes_("cell")
    header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created by: svo-infer HDF5 schema 1.00 ."
    with open(path, "r+b") as fh:
        fh.write(header.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02IM")
