"""The two-interaction data set (does SVO help prediction?), proper scores and coverage,
validation loss and early stopping, the deterministic regressor, clips from recordings
(``--data``).

CI-sized (tiny models, a few scenes); the statistical check that the whole-track posterior is
informative where the last window is not runs with ``--runslow``.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from diffusion import (
    DiffusionConfig,
    TrainConfig,
    constant_velocity,
    make_toy_clips,
    toy_posterior_draws,
    train,
)
from diffusion.evaluate import energy_score, full_metrics, kde_scores
from diffusion.regressor import regress, train_regressor
from diffusion.train import NoiseSchedule, plot_training, validation_loss
from svo_infer.sim.interactions import BETAS, ORIGINS, interaction_dataset

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
TINY = dict(channels=(8, 16, 16, 32), hidden_dim=16, cond_dim=32, svo_dim=8, steps=20)


# ---------------------------------------------------------------------- data set
def test_interaction_dataset_layout_truth_and_resume(tmp_path):
    d = interaction_dataset(2, seed=1, chunk_size=1, cache_dir=tmp_path)
    n = len(d)
    assert n == 2 * len(ORIGINS)  # two clips per scene, none lost
    c = d.clips
    assert c.target_history.shape == (n, 15, 6) and c.target_future.shape == (n, 25, 2)
    assert np.all(c.ego_id == c.target_id + 2)  # the ego is merger 2
    assert sorted(set(np.round(c.t0, 6))) == sorted(ORIGINS)
    # the clip's last history frame is at its origin: the target moves on continuously
    gap = (c.target_future[:, 0, 0] - c.target_history[:, -1, 0]).numpy()
    assert np.all((gap > 0) & (gap < 4.0))
    assert set(np.unique(d.beta)) <= set(BETAS)
    assert np.all((d.alpha >= 0) & (d.alpha <= 3 * np.pi / 4))
    assert d.draws.shape == (n, 100) and np.isfinite(d.draws).all()
    assert np.all(d.post_sd > 0) and np.all(d.window_sd > 0)
    # resumable: a removed chunk is recomputed, the other read back, identical results
    files = sorted(glob.glob(os.path.join(tmp_path, "*-arrays.npz")))
    assert len(files) == 2
    os.unlink(files[1])
    d2 = interaction_dataset(2, seed=1, chunk_size=1, cache_dir=tmp_path)
    assert d2.info["cached_chunks"] == 1
    np.testing.assert_allclose(d.draws, d2.draws, rtol=0, atol=1e-9)  # same up to rounding
    torch.testing.assert_close(d.clips.target_future, d2.clips.target_future, rtol=0, atol=1e-9)


def test_whole_track_posterior_is_informative(runslow, tmp_path):
    """The design's point: the first meeting reveals α; the last window alone does not."""
    if not runslow:
        pytest.skip("statistical check: run with --runslow")
    d = interaction_dataset(40, seed=2, chunk_size=40, cache_dir=tmp_path)
    r_track = np.corrcoef(d.alpha, d.post_mean)[0, 1]
    r_win = np.corrcoef(d.alpha, d.window_mean)[0, 1]
    # measured (seed 0, 40 scenes): 0.76 and 0.10
    assert r_track > 0.55 and r_track > r_win + 0.3, (r_track, r_win)
    assert d.post_sd.mean() < 0.8 * d.window_sd.mean()


# ---------------------------------------------------------------------- scores
def test_energy_score_and_kde_coverage_reward_calibration():
    g = torch.Generator().manual_seed(0)
    n = 800
    y = torch.randn(n, 25, 2, generator=g, dtype=torch.float64)
    x = torch.randn(n, 20, 25, 2, generator=g, dtype=torch.float64)
    es = {s: energy_score(s * x, y) for s in (0.3, 1.0, 3.0)}
    assert es[1.0] < es[0.3] and es[1.0] < es[3.0]  # proper: the true law scores best
    assert energy_score(y[:, None], y) == pytest.approx(0.0, abs=1e-12)
    cal = kde_scores(x, y)
    narrow = kde_scores(0.3 * x, y)
    wide = kde_scores(3.0 * x, y)
    for h in (1, 3, 5):
        assert 0.8 < cal[h][1] < 0.95  # K = 20 KDE: ~0.86 on a calibrated law
        assert narrow[h][1] < 0.4 and wide[h][1] > 0.98
        assert cal[h][0] < narrow[h][0] and cal[h][0] < wide[h][0]
    m = full_metrics(x, y)
    assert {"minADE", "ES", "NLL@3s", "cov90@5s", "RMSE@5s", "RMSEmean@1s"} <= set(m)
    point = full_metrics(y + 0.1, y)
    assert np.isnan(point["NLL@1s"]) and point["ES"] == pytest.approx(0.1 * np.sqrt(50))


# ---------------------------------------------------------------------- training
@pytest.fixture(scope="module")
def toy():
    clips, alpha = make_toy_clips(400, seed=21)
    draws = toy_posterior_draws(alpha, 30, seed=22)
    return clips, alpha, draws


def test_validation_loss_early_stopping_keeps_the_best_weights(toy):
    clips, _, draws = toy
    tr, va = clips[:320], clips[320:]
    tc = TrainConfig(
        iterations=60,
        batch_size=32,
        lr=3e-3,
        curriculum=None,
        progress=False,
        val_every=10,
        patience=2,
        val_repeats=2,
        seed=0,
    )
    res = train(tr, draws[:320], DiffusionConfig(**TINY), tc, val_clips=va, val_alpha=draws[320:])
    its = [i for i, _ in res.val_losses]
    assert its[:3] == [10, 20, 30] and all(b - a == 10 for a, b in zip(its, its[1:], strict=False))
    vals = [v for _, v in res.val_losses]
    assert res.best_iteration == its[int(np.argmin(vals))]
    if res.stopped_early:
        assert len(res.losses) < 60 and len(vals) - 1 - int(np.argmin(vals)) == 2
    # the returned EMA weights are the best evaluation's: same validation loss again
    from diffusion.train import _val_set

    vs = _val_set(va, draws[320:], res.predictor.stats, res.predictor.config, tc)
    again = validation_loss(res.predictor.model, vs[0], vs[1], NoiseSchedule(20), vs[2], vs[3])
    assert again == pytest.approx(min(vals), rel=1e-5)
    with pytest.raises(ValueError, match="validation"):
        train(tr, draws[:320], DiffusionConfig(**TINY), tc, val_clips=va)


def test_training_curve_png(tmp_path, toy):
    clips, _, draws = toy
    tc = TrainConfig(iterations=20, batch_size=32, progress=False, val_every=5, patience=0)
    res = train(
        clips[:300],
        draws[:300],
        DiffusionConfig(**TINY),
        tc,
        val_clips=clips[300:],
        val_alpha=draws[300:],
    )
    assert len(res.val_losses) == 4 and not res.stopped_early
    p = plot_training({"tiny": res}, str(tmp_path / "curve.png"))
    assert os.path.getsize(p) > 5000


def test_regressor_learns_the_svo_effect(toy):
    """The deterministic baseline uses α: with it, it beats CV and its α-blind twin."""
    clips, alpha, _ = toy
    tr, te = clips[:320], clips[320:]
    cfg = DiffusionConfig(**TINY)
    kw = dict(iterations=240, batch_size=64, lr=3e-3, val_every=60, patience=0, seed=0)
    with_a = train_regressor(tr, alpha[:320], cfg, val_clips=te, val_alpha=alpha[320:], **kw)
    blind = train_regressor(tr, None, DiffusionConfig(**TINY, use_svo=False), **kw)
    gt = te.target_future
    err = lambda p: float((p - gt).norm(dim=-1).mean())  # noqa: E731
    e_a, e_b = err(regress(with_a, te, alpha[320:])), err(regress(blind, te))
    e_cv = err(constant_velocity(te))
    assert e_a < 0.8 * e_cv and e_a < 0.9 * e_b, (e_a, e_b, e_cv)
    assert with_a.best_iteration is not None and len(with_a.val_losses) == 4


# ---------------------------------------------------------------------- CLI on a recording
def test_cli_train_from_a_recording(tmp_path):
    """``predict train --data FILE``: clips and whole-track posteriors from a recording."""
    from diffusion.cli import main

    rec = ROOT / "svo_infer" / "sample_data" / "merge" / "ngsim_merge.txt"
    out = tmp_path / "m.pt"
    rc = main(
        [
            "predict",
            "train",
            "--data",
            str(rec),
            "--out",
            str(out),
            "--size",
            "tiny",
            "--steps",
            "10",
            "--iterations",
            "6",
            "--batch-size",
            "8",
            "--val-every",
            "3",
            "--val-fraction",
            "0.3",
            "--quiet",
        ]
    )
    assert rc == 0 and out.exists()
    ck = torch.load(out, weights_only=True)
    assert ck["val_losses"].shape[1] == 2 and ck["val_losses"].shape[0] >= 1
    assert (tmp_path / "m-curve.png").exists()
