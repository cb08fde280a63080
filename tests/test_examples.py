"""Every example and notebook runs with tiny settings (as Pyro's tests/test_examples.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

EXAMPLES = [
    ["estimate_vehicle.py", "--sampler", "grid", "--stride", "10", "--max-windows", "3"],
    ["estimate_vehicle.py", "--sampler", "hmc", "--stride", "10", "--max-windows", "3",
     "--num-warmup", "50", "--num-samples", "50", "--num-chains", "2"],
    ["track_merge.py", "--sampler", "grid", "--stride", "3"],
    ["batch_recording.py", "--sampler", "grid", "--stride", "25", "--chunk-size", "64"],
]


@pytest.mark.parametrize("cmd", EXAMPLES, ids=lambda c: " ".join(c[:3]))
def test_example_runs(cmd, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    res = subprocess.run([sys.executable, str(ROOT / "examples" / cmd[0]), *cmd[1:], "--out", str(tmp_path)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert any(tmp_path.iterdir())


def test_train_predictor_example(tmp_path):
    script = ROOT / "examples" / "train_predictor.py"
    if not script.exists():
        pytest.skip("no predictor example")
    help_out = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True)
    assert help_out.returncode == 0


def test_merge_notebook_executes(tmp_path):
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(ROOT / "notebooks" / "merge_case_study.ipynb", as_version=4)
    os.environ["SVO_NOTEBOOK_QUICK"] = "1"
    os.environ["SVO_NOTEBOOK_OUT"] = str(tmp_path)
    os.environ.pop("SVO_NGSIM_I80", None)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    png = tmp_path / "merge_case_study.png"
    assert png.exists() and png.stat().st_size > 10_000
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "target (vehicle 1)" in text
