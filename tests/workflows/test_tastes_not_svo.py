"""The experiment experiments/tastes_not_svo/coverage.py runs (``--quick``) and its tables are
the per-driver rows' figures (the integration tier: tests/conftest.py)."""

from __future__ import annotations

import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "tastes_not_svo" / "coverage.py"


def _module():
    spec = importlib.util.spec_from_file_location("tastes_coverage", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quick_run_writes_the_tables(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--quiet", "--out", str(tmp_path)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "## Overall" in res.stdout
    md = (tmp_path / "default-quick.md").read_text(encoding="utf-8")
    df = pd.read_csv(tmp_path / "default-quick.csv")
    assert "| α [°] | noise | n | coverage |" in md
    assert len(df) == 3 and sorted(df["alpha_deg"].round(6)) == [0.0, 45.0, 90.0]
    assert (df["n_windows"] == 61).all()  # 12 s of window starts at 5 Hz
    assert df["progress_scale"].between(0.5, 2.0).all()
    assert (df["hdi_low"] <= df["hdi_high"]).all() and (df["sd"] > 0).all()
    inside = (df["hdi_low"] <= df["alpha"]) & (df["alpha"] <= df["hdi_high"])
    assert (inside == df["covered"]).all()


def test_tables_from_rows():
    mod = _module()
    a = np.array([0.0, 0.0, math.pi / 4, math.pi / 4])
    df = pd.DataFrame({
        "alpha": a, "alpha_deg": np.degrees(a), "noise": 1.0,
        "mean": [0.1, 0.5, 0.7, 1.5], "sd": [0.1, 0.1, 0.5, 0.2],
        "covered": [True, False, True, False], "confidently_wrong": [False, True, False, True],
        "desired_speed": 30.0, "desired_speed_used": [31.0, 33.0, 30.0, 30.0],
        "free_flow_source": ["own", "recording-free", "own", "own"],
    })
    cells, over = mod.tables(df)
    c0 = cells.iloc[0]
    assert c0["n"] == 2 and c0["coverage"] == 0.5 and c0["confidently wrong"] == 0.5
    assert c0["mean of means [°]"] == pytest.approx(math.degrees(0.3))
    assert c0["RMSE [°]"] == pytest.approx(math.degrees(math.sqrt((0.1**2 + 0.5**2) / 2)))
    assert c0["v_des bias [m/s]"] == pytest.approx(2.0)
    allrow = over[over["drivers"] == "all"].iloc[0]
    assert allrow["Spearman"] == pytest.approx(spearmanr(df["mean"], df["alpha"]).statistic)
    assert allrow["own free-flow speed"] == 0.75 and allrow["coverage"] == 0.5
