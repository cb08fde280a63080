"""Dataset-scale estimation (svo_infer.workflows.batch): batched = per-window, Dask = in-process,
crash and resume, bad input, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch

import svo_infer.workflows.batch as B
from svo_infer import data as D
from svo_infer import estimate, estimate_dataset, sample_data_path
from svo_infer.cli import main
from svo_infer.infer.samplers import HMC, Grid

HIGHD_SAMPLE = sample_data_path("highd/01_tracks.csv")
KEY = ["recording", "vehicle_id", "start_frame", "end_frame"]


def _write(make_tracks, directory, rec, vehicles=(1, 2, 3, 5), duration=8.0):
    tr = make_tracks(25.0, duration=duration, vehicles=list(vehicles), recording=f"{rec:02d}")
    return D.write_highd(tr, directory, recording_id=rec)


@pytest.fixture(scope="module")
def files(tmp_path_factory, make_tracks):
    """Three small HighD recordings (25 Hz): 4 vehicles × 8 s → 24 windows each at stride 5."""
    d = tmp_path_factory.mktemp("highd")
    return [_write(make_tracks, d, r) for r in (1, 2, 3)]


def _windows_of(path, stride=5):
    return D.windows(D.resample(D.read_tracks(path), hz=5), length=15, stride=stride)


def test_batched_grid_equals_per_window(files, tmp_path):
    table = estimate_dataset(files, tmp_path / "o", sampler="grid", chunk_size=10, progress=False)
    assert len(table) == 3 * 24 and not table.duplicated(KEY + ["source"]).any()
    assert table["chunk"].nunique() == 3 * 3  # chunks never span files: 10+10+4 per file
    w = _windows_of(files[1])
    rows = table[table["source"] == str(files[1].resolve())].reset_index(drop=True)
    for i in (0, 7, 23):
        one = estimate(w[i], sampler="grid", progress=False, warn=False).summary()
        assert one["mean"][0] == pytest.approx(rows["mean"][i], rel=1e-12, abs=1e-12)
        assert one["sd"][0] == pytest.approx(rows["sd"][i], rel=1e-12, abs=1e-12)
        assert rows.loc[i, KEY].tolist() == one.loc[0, KEY].tolist()
    # every file written, the manifest says every chunk is done
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert set(m["done"]) == {c["id"] for c in m["chunks"]}
    assert [s["windows"] for s in m["sources"]] == [24, 24, 24]
    assert all(len(s["sha256"]) == 64 and s["size"] > 0 and s["mtime"] for s in m["sources"])
    assert pd.read_parquet(tmp_path / "o" / "summary.parquet").equals(table.reset_index(drop=True))
    assert len(pd.read_csv(tmp_path / "o" / "summary.csv")) == len(table)
    import arviz as az

    idata = az.from_netcdf(str(tmp_path / "o" / "chunks" / "c00000.nc"))
    assert idata.posterior["alpha"].shape[-1] == 10
    assert not list((tmp_path / "o").rglob("*.tmp*"))


def test_batched_hmc_within_mcse(files, tmp_path):
    w = _windows_of(files[0])[[0, 9, 20]]
    hmc = HMC(num_warmup=100, num_samples=200, num_chains=2)
    table = estimate_dataset([w], tmp_path / "h", sampler=hmc, chunk_size=3, progress=False)
    for i in range(3):
        one = estimate(w[i], sampler=hmc, seed=11, progress=False, warn=False).summary()
        se = np.hypot(one["mcse_mean"][0], table["mcse_mean"][i])
        assert abs(one["mean"][0] - table["mean"][i]) < 4 * se + 1e-6, (i, one["mean"][0], table["mean"][i], se)


def test_local_cluster_gives_the_same_table(files, tmp_path):
    ref = estimate_dataset(files[:2], tmp_path / "a", sampler="grid", chunk_size=8, progress=False)
    client = B.local_client(2, threads_per_worker=1, processes=True)
    try:
        assert len(client.scheduler_info()["workers"]) == 2
        dist = estimate_dataset(files[:2], tmp_path / "b", sampler="grid", chunk_size=8, client=client,
                                progress=False)
        assert set(client.run(lambda: __import__("torch").get_num_threads()).values()) == {1}
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()
    pd.testing.assert_frame_equal(ref.drop(columns="source"), dist.drop(columns="source"))
    assert (ref["source"].str.replace(str(tmp_path / "a"), "") == dist["source"].str.replace(
        str(tmp_path / "b"), "")).all()


def test_crash_then_resume(files, tmp_path, monkeypatch):
    calls, crash = [], {"c00002"}
    real = B._estimate_chunk

    def flaky(wins, chunk_id, *a, **k):
        calls.append(chunk_id)
        if chunk_id in crash:
            crash.discard(chunk_id)
            raise RuntimeError("injected crash")
        return real(wins, chunk_id, *a, **k)

    monkeypatch.setattr(B, "_estimate_chunk", flaky)
    out = tmp_path / "r"
    with pytest.raises(RuntimeError, match="injected"):
        estimate_dataset(files[:2], out, sampler="grid", chunk_size=16, progress=False)
    assert calls == ["c00000", "c00001", "c00002"]
    assert sorted(p.name for p in (out / "chunks").iterdir()) == [
        "c00000.nc", "c00000.parquet", "c00001.nc", "c00001.parquet"]
    assert not (out / "summary.parquet").exists()
    calls.clear()
    table = estimate_dataset(files[:2], out, sampler="grid", chunk_size=16, progress=False)
    assert calls == ["c00002", "c00003"]  # finished chunks not recomputed
    assert table.attrs["reused"] == 2 and table.attrs["computed"] == 2
    assert len(table) == 48 and not table.duplicated(KEY + ["source"]).any()
    ref = estimate_dataset(files[:2], tmp_path / "clean", sampler="grid", chunk_size=16, progress=False)
    pd.testing.assert_frame_equal(table.drop(columns="source"), ref.drop(columns="source"))
    # a third run computes nothing; a different plan is refused
    calls.clear()
    assert estimate_dataset(files[:2], out, sampler="grid", chunk_size=16, progress=False).attrs["computed"] == 0
    assert calls == []
    with pytest.raises(ValueError, match="different plan.*stride"):
        estimate_dataset(files[:2], out, sampler="grid", chunk_size=16, stride=3, progress=False)
    with pytest.raises(ValueError, match="different plan.*sources"):
        estimate_dataset(files[:1], out, sampler="grid", chunk_size=16, progress=False)
    with pytest.raises(ValueError, match="different plan.*sampler"):  # the sampler's options are the plan's
        estimate_dataset(files[:2], out, sampler=Grid(grid_size=256), chunk_size=16, progress=False)


@pytest.mark.parametrize("corruption", ["nan", "missing"])
def test_bad_file_stops_before_any_work_or_is_skipped(tmp_path, corruption, caplog, make_tracks):
    good1, good2 = _write(make_tracks, tmp_path / "g1", 1), _write(make_tracks, tmp_path / "g2", 2)
    bad = _write(make_tracks, tmp_path / "bad", 7)
    raw = pd.read_csv(bad)
    if corruption == "nan":
        raw["x"] = raw["x"].astype(float)
        raw.loc[40, "x"] = np.nan
    else:
        raw = raw.drop(columns=["xVelocity"])
    raw.to_csv(bad, index=False)
    out = tmp_path / "o"
    with pytest.raises(D.DataError, match=r"07_tracks\.csv") as e:
        estimate_dataset([good1, bad, good2], out, sampler="grid", chunk_size=8, progress=False)
    assert ("line 42" in str(e.value)) if corruption == "nan" else ("xVelocity" in str(e.value))
    assert not (out / "chunks").exists() and not (out / "manifest.json").exists()
    table = estimate_dataset([good1, bad, good2], out, sampler="grid", chunk_size=8, skip_bad=True)
    assert "skipped" in caplog.text  # logged (svo_infer.workflows.batch logger), never printed
    assert [s["source"] for s in table.attrs["skipped"]] == [str(bad)]
    assert len(table) == 48 and set(table["recording"]) == {"01", "02"}


def test_missing_file_is_named(files, tmp_path):
    with pytest.raises(D.DataError, match="nope_tracks.csv: no such file"):
        estimate_dataset([files[0], tmp_path / "nope_tracks.csv"], tmp_path / "o", sampler="grid", progress=False)


def test_too_short_vehicles_are_counted(tmp_path, make_tracks):
    tr = make_tracks(25.0, duration=8.0, vehicles=[1, 2], recording="01", short_vehicle=True)
    p = D.write_highd(tr, tmp_path)
    table = estimate_dataset([p], tmp_path / "o", sampler="grid", progress=False)
    assert table.attrs["sources"][0]["vehicles_too_short"] == 1
    assert set(table["vehicle_id"]) == {1, 2}


def test_windows_are_spilled_as_npz_and_replanned_when_missing(files, tmp_path, caplog):
    """Spills are ``windows/sNNN.npz`` (Windows.save, no pickles) equal to the source's
    windows; a directory whose spills are gone is re-planned and keeps its finished chunks."""
    out = tmp_path / "s"
    table = estimate_dataset(files[:2], out, chunk_size=16, progress=False)
    spills = sorted(p.name for p in (out / "windows").iterdir())
    assert spills == ["s000.npz", "s001.npz"]
    back = D.Windows.load(out / "windows" / "s001.npz")
    ref = _windows_of(files[1])
    assert back.ids() == ref.ids() and back.states.dtype == ref.states.dtype
    assert (back.neighbour_mask == ref.neighbour_mask).all()
    for name in ("states", "actions", "neighbours", "desired_speed"):  # rebuilt: threads' rounding
        assert torch.allclose(getattr(back, name), getattr(ref, name), rtol=0, atol=1e-12), name
    for p in (out / "windows").iterdir():
        p.unlink()
    with caplog.at_level("WARNING", logger="svo_infer.workflows.batch"):
        again = estimate_dataset(files[:2], out, chunk_size=16, progress=False)
    assert "re-planning" in caplog.text
    assert again.attrs["reused"] == len(again["chunk"].unique()) and again.attrs["computed"] == 0
    pd.testing.assert_frame_equal(again, table)


def test_cli_batch_on_highd_sample(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["batch", HIGHD_SAMPLE, "--out", str(out), "--method", "grid", "--stride", "25",
               "--chunk-size", "64", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    table = pd.read_parquet(out / "summary.parquet")
    assert len(table) > 100 and table["vehicle_id"].nunique() == 24
    assert str(out / "summary.parquet") in text
    for name in ("competitive", "individualistic", "prosocial", "altruistic", "martyr-like"):
        assert name in text
    assert "-22.5°" in text and "112.5°" in text and "R-hat > 1.01" in text
    # the posterior predictive check and the sign flag are counted, as by estimate and track
    assert f"of {int(table['pit'].notna().sum())} windows flagged" in text, text
    assert "sign of α not identified" in text and f"{int(table['sign_unidentified'].sum())} of {len(table)}" in text
