"""Tests of the diffusion predictor (schedule, model, training, prediction, evaluation, CLI)."""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

import diffusion
from diffusion import (
    DDIMSolver,
    DDPMSolver,
    DiffusionConfig,
    NoiseSchedule,
    TemporalUNet,
    TrainConfig,
    as_alpha_draws,
    constant_velocity,
    curriculum_steps,
    encode,
    fit_stats,
    load_checkpoint,
    make_toy_clips,
    min_ade,
    predict,
    save_checkpoint,
    toy_posterior_draws,
    train,
)

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
TINY = dict(channels=(8, 16, 16, 32), hidden_dim=16, cond_dim=32, svo_dim=8, steps=20)


# ---------------------------------------------------------------------- schedule
def test_alpha_bar_monotone_in_unit_interval():
    s = NoiseSchedule(200)
    ab = s.alpha_bar
    assert ab.dtype == torch.float64 and ab.shape == (200,)
    assert torch.all(ab[1:] < ab[:-1])
    assert torch.all((ab > 0) & (ab < 1))
    assert float(s.betas.max()) <= 0.999 + 1e-15
    # abar_t equals the closed-form cosine ratio wherever beta is not clipped
    t = torch.arange(1, 200, dtype=torch.float64)
    f = torch.cos((t / 200 + 0.008) / 1.008 * math.pi / 2) ** 2
    f0 = math.cos(0.008 / 1.008 * math.pi / 2) ** 2
    torch.testing.assert_close(ab[:199], f / f0, rtol=1e-12, atol=1e-14)


def test_q_sample_moments_match_closed_form():
    s = NoiseSchedule(200)
    g = torch.Generator().manual_seed(0)
    x0 = torch.tensor([[1.5, -0.7]], dtype=torch.float64).expand(200_000, 2)
    for t in (1, 60, 150):
        xt = s.q_sample(
            x0,
            torch.full((x0.shape[0],), t),
            torch.randn(x0.shape, generator=g, dtype=torch.float64),
        )
        ab = float(s.alpha_bar[t - 1])
        se = math.sqrt((1 - ab) / x0.shape[0])
        assert torch.allclose(xt.mean(0), math.sqrt(ab) * x0[0], atol=5 * se)
        assert torch.allclose(
            xt.var(0), torch.full((2,), 1 - ab, dtype=torch.float64), rtol=0.02, atol=1e-6
        )


def test_reverse_step_with_true_eps_is_posterior_mean():
    s = NoiseSchedule(200)
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(64, 25, 2, generator=g, dtype=torch.float64)
    eps = torch.randn(64, 25, 2, generator=g, dtype=torch.float64)
    t = torch.randint(1, 201, (64,), generator=g)
    xt = s.q_sample(x0, t, eps)
    mean, var = s.q_posterior(x0, xt, t)
    torch.testing.assert_close(s.p_mean(xt, t, eps), mean, rtol=0, atol=1e-10)
    torch.testing.assert_close(s.predict_x0(xt, t, eps), x0, rtol=0, atol=1e-8)
    # closed form of the posterior variance: beta_t (1 - abar_{t-1}) / (1 - abar_t)
    ab, abp, b = s.alpha_bar[t - 1], s.alpha_bar_prev[t - 1], s.betas[t - 1]
    torch.testing.assert_close(var.reshape(-1), b * (1 - abp) / (1 - ab))


def test_solvers_recover_a_point_mass_with_the_oracle():
    s = NoiseSchedule(50)
    x_star = torch.tensor([0.3, -1.2], dtype=torch.float64)

    def oracle(x, u):  # exact eps for data = a point mass at x_star
        t = (u.double() * s.steps).round().long()
        ab = s.alpha_bar[t - 1][:, None]
        return (x - ab.sqrt() * x_star) / (1 - ab).sqrt()

    for smp in (
        DDIMSolver(s, 10),
        DDIMSolver(s, 50, clip_x0=None),
        DDPMSolver(s),
        DDPMSolver(s, 30),
    ):
        x = smp.sample(oracle, (16, 2), seed=0, dtype=torch.float64)
        torch.testing.assert_close(x, x_star.expand(16, 2), rtol=0, atol=1e-6)


def test_respacing_and_step_checks():
    s = NoiseSchedule(200)
    assert DDIMSolver(s, 20).timesteps[-1] == 200 and len(DDIMSolver(s, 20).timesteps) == 20
    full = DDPMSolver(s)
    torch.testing.assert_close(full.betas, s.betas)  # no respacing at T steps
    with pytest.raises(ValueError, match="1..200"):
        DDIMSolver(s, 201)
    with pytest.raises(ValueError, match="timesteps"):
        s.q_sample(torch.zeros(1, 2), torch.tensor([0]))


# ---------------------------------------------------------------------- data, features, model
@pytest.fixture(scope="module")
def toy():
    clips, alpha = make_toy_clips(700, seed=3)
    draws = toy_posterior_draws(alpha, 50, seed=4)
    return clips, alpha, draws


def test_toy_clips_depend_on_svo(toy):
    clips, alpha, _ = toy
    assert clips.target_history.shape == (700, 15, 6) and clips.target_future.shape == (700, 25, 2)
    assert clips.neighbour_history.shape[:3] == (700, 2, 15)
    a, b = make_toy_clips(5, seed=9), make_toy_clips(5, seed=9)
    assert torch.equal(a[0].target_future, b[0].target_future)
    dx = (clips.target_future[:, -1, 0] - constant_velocity(clips)[:, -1, 0]).numpy()
    assert np.corrcoef(alpha, dx)[0, 1] < -0.5  # high alpha yields: falls behind CV


def test_alpha_draw_formats():
    n = 4
    arr = np.random.default_rng(0).normal(size=(n, 7))
    assert as_alpha_draws(arr, n).shape == (n, 7)
    post = type("P", (), {"draws": np.random.default_rng(0).normal(size=(3, 5, n))})()
    d = as_alpha_draws(post, n)
    assert d.shape == (n, 15)
    np.testing.assert_allclose(d[1].numpy(), post.draws[:, :, 1].reshape(-1))
    assert torch.all(as_alpha_draws(0.5, n) == 0.5)
    with pytest.raises(ValueError, match="3 rows but there are 4 clips"):
        as_alpha_draws(arr[:3], n)


@pytest.mark.parametrize(
    "flags",
    [
        {},
        dict(use_svo=False, use_plan=False),
        dict(use_history=False),
        dict(use_svo=False, use_plan=False, use_history=False),
    ],
)
def test_model_shapes_and_flags(toy, flags):
    clips = toy[0][:6]
    cfg = DiffusionConfig(**TINY, **flags)
    model = TemporalUNet(cfg)
    f = encode(clips, fit_stats(clips))
    out = model(
        torch.randn(6, 25, 2),
        torch.rand(6),
        torch.rand(6),
        f.target,
        f.others,
        f.others_mask,
        f.plan,
    )
    assert out.shape == (6, 25, 2)
    default = DiffusionConfig()
    assert default.channels == (64, 128, 256, 512) and default.dilations == (1, 2, 4, 8)
    assert (default.steps, default.svo_dim, default.cond_dim, default.kernel_size) == (
        200,
        16,
        64,
        3,
    )


def test_features_round_trip(toy):
    clips = toy[0][:50]
    stats = fit_stats(clips)
    f = encode(clips, stats)
    back = diffusion.decode_future(f.x0, clips, stats)
    torch.testing.assert_close(back, clips.target_future, rtol=0, atol=1e-4)
    assert f.x0.std().item() == pytest.approx(1.0, abs=0.05)


def test_curriculum_rule():
    assert curriculum_steps(1.0) == 100 and curriculum_steps(0.01) == 200
    assert curriculum_steps(0.275) == 150
    clips, alpha = make_toy_clips(40, seed=0)
    vague = toy_posterior_draws(alpha, 30, sd=0.6, seed=1)
    sharp = toy_posterior_draws(alpha, 30, sd=0.02, seed=1)
    res = train(
        clips,
        [vague, sharp],
        DiffusionConfig(**{**TINY, "steps": 40}),
        TrainConfig(iterations=4, batch_size=8, curriculum=(20, 40), progress=False),
    )
    assert res.steps_schedule == [20, 20, 40, 40]


# ---------------------------------------------------------------------- prediction
@pytest.fixture(scope="module")
def tiny_predictor(toy):
    clips, _, draws = toy
    res = train(
        clips[:64],
        draws[:64],
        DiffusionConfig(**TINY),
        TrainConfig(iterations=5, batch_size=16, curriculum=(10, 20), progress=False),
    )
    return res


def test_predict_shapes_determinism_and_split(toy, tiny_predictor):
    clips, _, draws = toy
    te, d = clips[600:605], draws[600:605]
    p1 = predict(tiny_predictor.predictor, te, d, k=4, m=3, seed=7)
    p2 = predict(tiny_predictor.predictor, te, d, k=4, m=3, seed=7)
    p3 = predict(tiny_predictor.predictor, te, d, k=4, m=3, seed=8)
    assert p1.samples.shape == (5, 4, 3, 25, 2) and p1.samples.dtype == torch.float64
    assert p1.alpha.shape == (5, 4) and p1.aleatoric.shape == (5, 25, 2, 2)
    assert torch.equal(p1.samples, p2.samples) and torch.equal(p1.alpha, p2.alpha)
    assert not torch.equal(p1.samples, p3.samples)
    # alpha draws come from each clip's own posterior draws
    for i in range(5):
        assert all(float(a) in set(d[i].tolist()) for a in p1.alpha[i])
    # law of total covariance with population estimators, exactly
    flat = p1.trajectories
    dev = flat - flat.mean(1, keepdim=True)
    total = (dev[..., :, None] * dev[..., None, :]).mean(1)
    torch.testing.assert_close(p1.aleatoric + p1.epistemic, total, rtol=0, atol=1e-10)
    assert torch.all(torch.linalg.eigvalsh(p1.aleatoric) > -1e-9)
    # DDPM works too
    assert predict(tiny_predictor.predictor, te, d, k=2, solver="ddpm").samples.shape == (
        5,
        2,
        1,
        25,
        2,
    )


def test_checkpoint_round_trip(tmp_path, toy, tiny_predictor):
    clips, _, draws = toy
    path = save_checkpoint(tmp_path / "m.pt", tiny_predictor)
    raw = torch.load(path, weights_only=True)
    assert raw["config"]["channels"] == list(TINY["channels"]) and "stats" in raw
    loaded = load_checkpoint(path)
    te = clips[600:604]
    a = predict(tiny_predictor.predictor, te, draws[600:604], k=3, seed=1)
    b = predict(loaded, te, draws[600:604], k=3, seed=1)
    assert torch.equal(a.samples, b.samples)
    with pytest.raises(ValueError, match="not a diffusion checkpoint"):
        torch.save({"x": torch.zeros(1)}, tmp_path / "bad.pt")
        load_checkpoint(tmp_path / "bad.pt")


# ---------------------------------------------------------------------- learning (CI-sized)
@pytest.mark.statistical
def test_svo_conditioning_beats_cv_and_vanilla(toy):
    """A tiny model, ~300 iterations, T = 50 with DDIM-20 sampling, on futures that depend on α."""
    clips, alpha, draws = toy
    tr, te = clips[:600], clips[600:]
    cfg_kw = dict(channels=(16, 32, 32, 64), hidden_dim=32, steps=50)
    tc = TrainConfig(iterations=300, lr=2e-3, curriculum=(25, 50), progress=False, seed=0)
    full = train(tr, draws[:600], DiffusionConfig(**cfg_kw), tc).predictor
    vanilla = train(
        tr, None, DiffusionConfig(**cfg_kw, use_svo=False, use_plan=False), tc
    ).predictor
    gt = te.target_future
    cv = min_ade(constant_velocity(te), gt)
    m_full = min_ade(predict(full, te, alpha[600:], k=10, steps=20).trajectories, gt)
    m_van = min_ade(predict(vanilla, te, None, k=10, steps=20).trajectories, gt)
    print(
        f"\nminADE_10 on held-out toy clips: CV {cv:.3f}  vanilla {m_van:.3f}  SVO-conditioned {m_full:.3f}"
    )
    assert m_full < cv
    assert m_full < m_van


# ---------------------------------------------------------------------- CLI and example
def test_cli_train_sample_evaluate(tmp_path):
    parser = argparse.ArgumentParser(prog="svo-infer")
    sub = parser.add_subparsers(dest="command", required=True)
    diffusion.cli.register(sub)
    ck = str(tmp_path / "c.pt")
    common = ["--toy", "24", "--quiet"]
    args = parser.parse_args(
        [
            "predict",
            "train",
            *common,
            "--out",
            ck,
            "--iterations",
            "3",
            "--steps",
            "10",
            "--channels",
            "8,8,16,16",
        ]
    )
    assert args.func(args) == 0 and os.path.exists(ck)
    out = str(tmp_path / "s.npz")
    args = parser.parse_args(
        [
            "predict",
            "sample",
            *common,
            "--checkpoint",
            ck,
            "--out",
            out,
            "--k",
            "3",
            "--m",
            "2",
            "--data-seed",
            "5",
        ]
    )
    assert args.func(args) == 0
    with np.load(out) as z:
        assert z["samples"].shape == (24, 3, 2, 25, 2)
    rep = str(tmp_path / "rep")
    args = parser.parse_args(
        [
            "predict",
            "evaluate",
            *common,
            "--checkpoint",
            ck,
            "--out",
            rep,
            "--k",
            "2",
            "--sampler",
            "ddim",
            "--sample-steps",
            "5",
        ]
    )
    assert args.func(args) == 0
    for name in (
        "main_table.md",
        "main_table.csv",
        "ablation_table.csv",
        "rmse_table.md",
        "predictions.png",
    ):
        assert os.path.exists(os.path.join(rep, name))
    with pytest.raises(SystemExit):
        parser.parse_args(["predict"])


def test_cli_reads_clips_saved_by_the_container(tmp_path):
    """``--clips`` is a :meth:`Clips.save` file and ``--alpha`` an ``.npz`` with ``draws``:
    the CLI samples from them (the one clip format, see tests/data/test_windows.py)."""
    clips, alpha = make_toy_clips(4, seed=0)
    clips.save(tmp_path / "c.npz")
    np.savez(tmp_path / "a.npz", draws=toy_posterior_draws(alpha, 5, seed=1))
    parser = argparse.ArgumentParser(prog="svo-infer")
    diffusion.cli.register(parser.add_subparsers(dest="command", required=True))
    ck = str(tmp_path / "c.pt")
    data = ["--clips", str(tmp_path / "c.npz"), "--alpha", str(tmp_path / "a.npz"), "--quiet"]
    args = parser.parse_args(
        [
            "predict",
            "train",
            *data,
            "--out",
            ck,
            "--iterations",
            "2",
            "--steps",
            "10",
            "--channels",
            "8,8,16,16",
        ]
    )
    assert args.func(args) == 0
    out = str(tmp_path / "s.npz")
    args = parser.parse_args(
        [
            "predict",
            "sample",
            *data,
            "--checkpoint",
            ck,
            "--out",
            out,
            "--k",
            "2",
            "--sample-steps",
            "3",
        ]
    )
    assert args.func(args) == 0
    with np.load(out) as z:
        assert z["samples"].shape == (4, 2, 1, 25, 2)


def test_example_runs_with_tiny_settings(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "train_predictor", ROOT / "examples" / "train_predictor.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ev = mod.main(
        [
            "--steps",
            "10",
            "--channels",
            "8,8,16,16",
            "--iterations",
            "5",
            "--n-train",
            "32",
            "--n-test",
            "8",
            "--k",
            "3",
            "--out",
            str(tmp_path),
            "--quiet",
        ]
    )
    assert set(ev.ablation["Variant"]) >= {
        "DDPM (no social/plan)",
        "Fixed alpha=45 deg",
        "Without EV future plan",
    }
    assert (tmp_path / "ablation_table.md").exists() and (tmp_path / "predictions.png").exists()
