"""Every bad-input case (malformed files of each format) raises DataError naming file, row and column."""

import re

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from svo_infer import data as D
from svo_infer.data.loaders.ngsim import NGSIM_COLUMNS

SMALL = dict(frame_rate=10.0, duration=3.0, vehicles=[1, 2, 3])
HS = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@pytest.fixture(scope="module")
def small(make_tracks):
    return make_tracks(**SMALL)


def _txt(tmp_path, tr, name="a.txt"):
    return D.write_ngsim(tr, tmp_path / name)


def _raw(p):
    return pd.read_csv(p, sep=r"\s+", header=None, names=NGSIM_COLUMNS)


def _put(raw, p):
    raw.to_csv(p, sep=" ", header=False, index=False, na_rep="nan")


def test_txt_short_row(tmp_path, small):
    p = _txt(tmp_path, small)
    lines = p.read_text().splitlines()
    lines[9] = " ".join(lines[9].split()[:-1])
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        D.DataError, match=r"a\.txt, line 10, column 'Time_Headway': expected 18 fields, found 17"
    ):
        D.read_ngsim(p)


def test_missing_column_csv(tmp_path, small):
    p = D.write_ngsim(small, tmp_path / "a.csv", fmt="csv")
    pd.read_csv(p).drop(columns=["Local_Y"]).to_csv(p, index=False)
    with pytest.raises(D.DataError, match=r"a\.csv: missing required column.*'Local_Y'"):
        D.read_ngsim(p)


def test_txt_wrong_column_count(tmp_path, small):
    p = _txt(tmp_path, small)
    _put(_raw(p).drop(columns=["Lane_ID"]), p)
    with pytest.raises(D.DataError, match="18 whitespace-separated columns.*found 17"):
        D.read_ngsim(p)


@pytest.mark.parametrize("value,kind", [(np.nan, "NaN"), (np.inf, "infinite")])
def test_nan_inf(tmp_path, small, value, kind):
    p = _txt(tmp_path, small)
    raw = _raw(p)
    raw.loc[7, "Local_X"] = value
    _put(raw, p)
    with pytest.raises(D.DataError, match=rf"a\.txt, line 8, column 'Local_X': {kind}"):
        D.read_ngsim(p)


def test_duplicate_vehicle_frame(tmp_path, small):
    p = _txt(tmp_path, small)
    raw = _raw(p)
    raw = pd.concat([raw.iloc[:11], raw.iloc[[5]], raw.iloc[11:]], ignore_index=True)
    _put(raw, p)
    with pytest.raises(
        D.DataError,
        match=r"line 12, columns 'Vehicle_ID'/'Frame_ID': duplicate \(vehicle 1, frame 105\), first seen at line 6",
    ):
        D.read_ngsim(p)


def test_frames_backwards(tmp_path, small):
    p = _txt(tmp_path, small)
    raw = _raw(p)
    raw.iloc[[3, 4]] = raw.iloc[[4, 3]].to_numpy()
    _put(raw, p)
    with pytest.raises(
        D.DataError, match=r"line 5, column 'Frame_ID': frames go backwards.*vehicle 1"
    ):
        D.read_ngsim(p)


def test_validate_canonical(small):
    bad = small.copy()
    bad.loc[4, "vy"] = np.nan
    with pytest.raises(D.DataError, match=r"tbl, row 4, column 'vy': NaN"):
        D.validate_tracks(bad, "tbl")
    with pytest.raises(D.DataError, match="missing required column.*'speed'"):
        D.validate_tracks(small.drop(columns=["speed"]), "tbl")


def test_unknown_vehicle_and_too_short(make_tracks):
    tr = D.resample(make_tracks(10.0, short_vehicle=True), 5)
    with pytest.raises(D.DataError, match=r"unknown vehicle id 77; valid ids include 1, 2, 3"):
        D.windows(tr, vehicle_id=77)
    with pytest.raises(
        D.DataError, match=r"vehicle 9 .* 8 consecutive frames at 5 Hz; a window needs 15"
    ):
        D.windows(tr, vehicle_id=9)


@pytest.mark.parametrize("missing", ["tracksMeta", "recordingMeta"])
def test_highd_without_meta(tmp_path, missing, make_tracks):
    tr = make_tracks(25.0, duration=2.0, vehicles=[1, 2])
    p = D.write_highd(tr, tmp_path)
    (tmp_path / f"01_{missing}.csv").unlink()
    with pytest.raises(
        D.DataError, match=rf"01_tracks\.csv: HighD needs 01_{missing}\.csv beside it"
    ):
        D.read_highd(p)
    with pytest.raises(D.DataError, match=f"01_{missing}"):
        D.read_tracks(p)


def test_neither_format(tmp_path):
    p = tmp_path / "weather.csv"
    pd.DataFrame({"date": ["2020-01-01"], "rain_mm": [3.0]}).to_csv(p, index=False)
    with pytest.raises(
        D.DataError,
        match=r"weather\.csv is neither NGSIM, HighD nor a conv-social-pooling \.mat: found columns \['date', 'rain_mm'\]",
    ):
        D.read_tracks(p)
    q = tmp_path / "notes.txt"
    q.write_text("1 2 3\n4 5 6\n")
    with pytest.raises(D.DataError, match="is neither NGSIM.*3 whitespace-separated column"):
        D.read_tracks(q)
    m = tmp_path / "other.mat"
    import scipy.io as sio

    sio.savemat(m, {"a": np.zeros(3)})
    with pytest.raises(D.DataError, match="needs variable 'traj'"):
        D.read_tracks(m)


# ---- property-based: corrupted rows always raise DataError naming the row and column ----

CORRUPT = st.sampled_from(["nan", "inf", "duplicate", "swap", "drop_column"])


@HS
@given(
    kind=CORRUPT,
    row=st.integers(0, 80),
    col=st.sampled_from(["Local_X", "Local_Y", "Frame_ID", "v_Length", "Lane_ID"]),
)
def test_ngsim_corrupted_rows(tmp_path, small, kind, row, col):
    p = _txt(tmp_path, small, "h.txt")
    csv = D.write_ngsim(small, tmp_path / "h.csv", fmt="csv")
    raw = _raw(p)
    if kind in ("nan", "inf"):
        raw[col] = raw[col].astype(float)
        raw.loc[row, col] = np.nan if kind == "nan" else -np.inf
        expect = rf"line {row + 1}, column '{col}'"
    elif kind == "duplicate":
        raw = pd.concat(
            [raw.iloc[: row + 1], raw.iloc[[row]], raw.iloc[row + 1 :]], ignore_index=True
        )
        expect = rf"line {row + 2}, columns 'Vehicle_ID'/'Frame_ID': duplicate"
    elif kind == "swap":
        r = row - (row % 30 == 29)  # keep both rows within one vehicle (30 rows each)
        raw.iloc[[r, r + 1]] = raw.iloc[[r + 1, r]].to_numpy()
        expect = rf"line {r + 2}, column 'Frame_ID': frames go backwards"
    else:
        c = pd.read_csv(csv).drop(columns=[col])
        c.to_csv(csv, index=False)
        with pytest.raises(D.DataError, match=rf"missing required column.*'{col}'"):
            D.read_tracks(csv)
        return
    _put(raw, p)
    with pytest.raises(D.DataError, match=expect):
        D.read_tracks(p)


@HS
@given(
    kind=CORRUPT,
    row=st.integers(0, 140),
    col=st.sampled_from(["x", "y", "xVelocity", "frame", "laneId"]),
)
def test_highd_corrupted_rows(tmp_path, kind, row, col, make_tracks):
    tr = make_tracks(25.0, duration=2.0, vehicles=[1, 2, 3])  # 50 rows per vehicle
    p = D.write_highd(tr, tmp_path)
    raw = pd.read_csv(p)
    if kind in ("nan", "inf"):
        raw[col] = raw[col].astype(float)
        raw.loc[row, col] = np.nan if kind == "nan" else np.inf
        expect = rf"line {row + 2}, column '{col}'"
    elif kind == "duplicate":
        raw = pd.concat(
            [raw.iloc[: row + 1], raw.iloc[[row]], raw.iloc[row + 1 :]], ignore_index=True
        )
        expect = rf"line {row + 3}, columns 'id'/'frame': duplicate"
    elif kind == "swap":
        r = row - (row % 50 == 49)
        raw.iloc[[r, r + 1]] = raw.iloc[[r + 1, r]].to_numpy()
        expect = rf"line {r + 3}, column 'frame': frames go backwards"
    else:
        raw = raw.drop(columns=[col])
        expect = rf"missing required column.*'{col}'"
    raw.to_csv(p, index=False)
    with pytest.raises(D.DataError, match=expect) as e:
        D.read_tracks(p)
    assert re.search(r"01_tracks\.csv", str(e.value))


@HS
@given(
    kind=st.sampled_from(["nan", "inf", "duplicate", "shuffle", "drop_column"]),
    row=st.integers(0, 80),
    col=st.sampled_from(["x", "y", "vx", "frame", "lane_id", "length"]),
)
def test_canonical_corrupted_rows(small, kind, row, col):
    bad = small.copy()
    if kind in ("nan", "inf"):
        bad[col] = bad[col].astype(float)
        bad.loc[row, col] = np.nan if kind == "nan" else np.inf
        expect = rf"row {row}, column '{col}'"
    elif kind == "duplicate":
        bad = pd.concat([bad, bad.iloc[[row]]], ignore_index=True)
        expect = "duplicate"
    elif kind == "shuffle":
        bad = bad.sample(frac=1.0, random_state=row).reset_index(drop=True)
        expect = "frames go backwards"
    else:
        bad = bad.drop(columns=[col])
        expect = rf"missing required column.*'{col}'"
    with pytest.raises(D.DataError, match=expect):
        D.validate_tracks(bad, "tbl")
