"""The svo-infer command line on files written in the real formats."""

from __future__ import annotations

import pandas as pd
import pytest
from _tracks import make_tracks

from svo_infer.cli import build_parser, main
from svo_infer.data import write_ngsim


@pytest.fixture(scope="module")
def ngsim_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "tracks.txt"
    write_ngsim(make_tracks(), path, fmt="txt")
    return path


def test_inspect_prints_summary(ngsim_file, capsys):
    assert main(["data", "inspect", str(ngsim_file)]) == 0
    out = capsys.readouterr().out
    assert "5 vehicle" in out and "10 Hz" in out


def test_estimate_writes_outputs(ngsim_file, tmp_path, capsys):
    out = tmp_path / "est"
    rc = main(["estimate", str(ngsim_file), "--vehicle", "1", "--method", "grid", "--stride", "10",
               "--out", str(out), "--quiet"])
    assert rc == 0
    table = pd.read_csv(out / "summary.csv")
    assert {"mean", "sd", "hdi_low", "hdi_high", "r_hat", "ess_bulk"} <= set(table.columns)
    assert (out / "posterior.nc").stat().st_size > 0
    assert (out / "posterior.png").stat().st_size > 0


def test_estimate_unknown_vehicle_is_a_clear_error(ngsim_file, tmp_path, capsys):
    rc = main(["estimate", str(ngsim_file), "--vehicle", "999", "--out", str(tmp_path), "--quiet"])
    assert rc == 2
    assert "999" in capsys.readouterr().err


def test_estimate_frames_outside_track(ngsim_file, tmp_path):
    with pytest.raises(SystemExit, match="no window"):
        main(["estimate", str(ngsim_file), "--vehicle", "1", "--frames", "0:5", "--out", str(tmp_path),
              "--method", "grid", "--quiet"])


def test_predict_subcommand_is_registered():
    parser = build_parser()
    args = parser.parse_args(["predict", "train", "--toy", "10", "--out", "x.pt"])
    assert args.command == "predict"
