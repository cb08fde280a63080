"""The suite of "does SVO help prediction?" end to end at toy size: data, split, training of
the members, every table and figure of :func:`diffusion.experiment.evaluate_suite`, and the
claim's figures recomputed from the main table."""

from __future__ import annotations

import json
import logging
import math
import os

import numpy as np
import pandas as pd
import pytest
import torch

from diffusion.experiment import claim, evaluate_suite, load_data, train_variant

torch.set_num_threads(1)

FILES = (
    "main_table.md",
    "main_table.csv",
    "claim.json",
    "by_alpha.md",
    "epistemic.md",
    "epistemic.csv",
    "samplers.md",
    "samplers.csv",
    "training_curves.png",
    "predictions.png",
    "epistemic.png",
)


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    root = tmp_path_factory.mktemp("suite")
    data, splits = load_data(20, 0, cache_dir=root / "cache", chunk_size=20)
    assert sum(len(p) for p in splits.values()) == len(data)
    assert all(len(p) for p in splits.values())  # train, validation and test all hold clips
    out = str(root / "out")
    for name in ("post", "true", "nosvo"):
        curve = train_variant(name, splits, out, size="tiny", steps=10, iterations=4, val_every=2)
        assert curve["iterations_run"] == 4 and curve["train_clips"] == len(splits["train"])
    return out, splits


def _same(a: dict, b: dict) -> bool:
    """Equal dicts, NaN equal to NaN and floats to 1e-12."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, dict):
            if not (isinstance(y, dict) and _same(x, y)):
                return False
        elif isinstance(x, float) and isinstance(y, float):
            if not (math.isnan(x) and math.isnan(y) or math.isclose(x, y, rel_tol=1e-12)):
                return False
        elif x != y:
            return False
    return True


def test_evaluate_suite_writes_every_table_and_figure(suite, caplog):
    out, splits = suite
    with caplog.at_level(logging.INFO, logger="diffusion.experiment"):
        tables = evaluate_suite(
            out, splits, k=3, sample_steps=2, ddpm_clips=4, epi_k=2, epi_m=2, progress=True
        )
    missing = [f for f in FILES if not os.path.exists(os.path.join(out, f))]
    assert not missing, missing
    main = tables["main"]
    # 2 baselines, no SVO, posterior draws, 7 inference-time ablations of post, the oracle
    assert len(main) == 11
    assert list(main.Model[:2]) == ["Constant velocity", "Constant acceleration"]
    assert "Posterior α draws: minADE" in caplog.text  # progress goes to the log
    csv = pd.read_csv(os.path.join(out, "main_table.csv"))
    assert list(csv.Model) == list(main.Model)
    num = main.select_dtypes("number").columns
    assert np.allclose(csv[num].to_numpy(float), main[num].to_numpy(float), equal_nan=True)
    # the claim's figures, recomputed by hand from the main table
    r = main.set_index("Model")
    post = r.loc["Posterior α draws"]
    ctl = r.loc["No SVO (plan + history)"]
    orc = r.loc["True-α model (oracle)"]
    c = tables["claim"]
    assert c["minADE gain vs control [%]"] == pytest.approx(100 * (1 - post.minADE / ctl.minADE))
    assert c["ES gain vs control [%]"] == pytest.approx(100 * (1 - post.ES / ctl.ES))
    den = ctl.minADE - orc.minADE
    want = (ctl.minADE - post.minADE) / den if den > 0 else math.nan
    assert c["gap closed (minADE)"] == pytest.approx(want, nan_ok=True)
    fixed = [r.loc[f"Fixed α = {d}°", "minADE"] for d in (0, 45, 90)]
    assert c["beats every fixed α (minADE)"] == bool(all(post.minADE < f for f in fixed))
    with open(os.path.join(out, "claim.json")) as f:
        assert _same(json.load(f), c)
    assert _same(claim(main), c)
    # the solver table: DDPM at T first, its ratio to itself 1
    sm = tables["samplers"]
    assert sm.kind.iloc[0] == "ddpm" and sm.steps.iloc[0] == 10
    assert sm["minADE vs DDPM"].iloc[0] == 1.0 and len(sm) == 11
