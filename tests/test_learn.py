"""Reward learning (marginal likelihood), temporal attention, population model, CLI fit-reward."""

from __future__ import annotations

import math
from pathlib import Path

import arviz as az
import numpy as np
import pytest
import torch
from _windows import laplace_windows, synthetic_windows

from svo_infer.attention import TemporalAttention
from svo_infer.distributions import TruncatedNormal
from svo_infer.inference import default_prior, estimate
from svo_infer.learn import _Derivs, _laplace_ll, _quadrature, fit_reward, marginal_log_likelihood
from svo_infer.likelihood import laplace_log_likelihood
from svo_infer.population import fit_population
from svo_infer.reward import FEATURES, RewardModel, default_weights

SAMPLE = Path(__file__).resolve().parents[1] / "svo_infer" / "sample_data" / "highd" / "01_tracks.csv"
TRUE_W = {**default_weights(), "speed": 2 * default_weights()["speed"], "proximity": 0.5 * default_weights()["proximity"]}
# Identifiable on these synthetic contexts (see the report): effort is fixed (scale), accel is
# collinear with effort, headway / lane_change are rarely active here → held at their truth.
LEARN = ("speed", "lateral", "jerk", "proximity")
# Stated tolerances; measured on this seed (240 train windows): speed −1.7 %, lateral +1.1 %,
# proximity +25.6 %, jerk +47.7 % (jerk's curvature is ~5 % of effort's: weakly identified).
REL_TOL = {"speed": 0.10, "lateral": 0.15, "jerk": 0.60, "proximity": 0.35}


def _site(n, reward, seed, prior=None):
    base = synthetic_windows(n, seed=seed)
    g = torch.Generator().manual_seed(seed)
    prior = prior or default_prior()
    alpha = prior.icdf(torch.rand(n, generator=g, dtype=torch.float64))
    return laplace_windows(base, alpha, reward=reward, seed=seed), alpha


@pytest.fixture(scope="module")
def recovery():
    w, _ = _site(300, RewardModel(weights=TRUE_W), seed=1)
    tr, va = w[np.arange(240)], w[np.arange(240, 300)]
    start = RewardModel(weights={k: v for k, v in TRUE_W.items() if k not in LEARN})  # defaults for LEARN
    res = fit_reward(tr, va, reward=start, learn=LEARN, optimizer="lbfgs", epochs=3, patience=1, grid=32,
                     progress=False)
    return res, tr, va


def test_step_contraction_and_fast_laplace_match_library():
    w = synthetic_windows(6, seed=2)
    r = RewardModel()
    th = r.weight_vector()
    a = _Derivs(w, r, "sum").groups(th)
    s = (torch.tensor(r.gamma, dtype=torch.float64) ** torch.arange(w.horizon - 1)).expand(6, -1)
    b = _Derivs(w, r, "step").groups(th, torch.arange(6), s)
    torch.testing.assert_close(a[1], b[1], rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(a[2], b[2], rtol=1e-10, atol=1e-10)
    nodes, _ = _quadrature(default_prior(), 16)
    eta = torch.log(th).clone().requires_grad_(True)
    D = _Derivs(w, r, "sum")
    ll_fast, _ = _laplace_ll(D.groups(torch.exp(eta)), nodes)
    (g_fast,) = torch.autograd.grad(ll_fast.sum(), eta)
    ll_ref, _ = laplace_log_likelihood(D.groups(torch.exp(eta)), nodes[:, None].expand(-1, 6))
    (g_ref,) = torch.autograd.grad(ll_ref.sum(), eta)
    torch.testing.assert_close(ll_fast, ll_ref, rtol=1e-10, atol=1e-9)
    torch.testing.assert_close(g_fast, g_ref, rtol=1e-8, atol=1e-8)


def test_fit_reward_recovers_weights(recovery):
    res, _, _ = recovery
    rel = {k: res.reward.weights[k] / TRUE_W[k] - 1 for k in LEARN}
    print("relative errors", {k: round(v, 3) for k, v in rel.items()},
          "val loglik default/fitted", res.val_loglik_default, res.val_loglik_fitted)
    for k in LEARN:
        assert abs(rel[k]) < REL_TOL[k], (k, res.reward.weights[k], TRUE_W[k])
    assert res.reward.weights["effort"] == TRUE_W["effort"]  # fixed scale
    assert res.val_loglik_fitted > res.val_loglik_default + 0.05
    assert list(res.history.columns[:3]) == ["epoch", "train_nll", "val_nll"]


def test_attention_weights_and_not_worse(recovery):
    res_off, tr, va = recovery
    tr, va = tr[np.arange(120)], va
    att = TemporalAttention()
    w0 = att.step_weights(tr)
    torch.testing.assert_close(w0, torch.ones_like(w0))  # fresh head: attention off exactly
    res_on = fit_reward(tr, va, reward=res_off.reward, learn=LEARN, attention=att, optimizer="lbfgs",
                        epochs=2, patience=1, grid=32, progress=False, lbfgs_iter=8)
    w = res_on.step_weights(va)
    T = va.horizon - 1
    assert w.shape == (len(va), T)
    assert torch.isfinite(w).all() and (w > 0).all()
    torch.testing.assert_close(w.sum(-1), torch.full((len(va),), float(T), dtype=torch.float64))
    off = float(marginal_log_likelihood(va, res_off.reward, grid=32).mean())
    on = res_on.val_loglik_fitted
    print(f"held-out marginal loglik per window: attention off {off:.4f}, on {on:.4f}")
    assert on >= off - 0.02
    # the trained module round-trips through JSON and registers with Pyro
    att2 = TemporalAttention.from_json(res_on.attention_state)
    torch.testing.assert_close(att2.step_weights(va), w)
    import pyro

    pyro.clear_param_store()
    res_on.attention.register("temporal_attention")
    assert any(k.startswith("temporal_attention$$$") for k in pyro.get_param_store().keys())


def test_reward_json_round_trip_and_estimate(recovery, tmp_path):
    res, _, va = recovery
    p = tmp_path / "reward.json"
    res.reward.save(p)
    back = RewardModel.load(p)
    assert back.weights == pytest.approx(res.reward.weights) and back.gamma == res.reward.gamma
    assert "pickle" not in p.read_text()
    post = estimate(va[np.arange(4)], reward=back, method="grid", num_samples=20, num_chains=1,
                    progress=False, warn=False)
    assert np.isfinite(post.mean).all()


def test_population_recovers_mu_sigma():
    mu, sigma = 0.5, 0.35
    reward = RewardModel(weights={k: 10 * v for k, v in default_weights().items()})  # informative windows
    w, _ = _site(30, reward, seed=3, prior=TruncatedNormal(mu, sigma, -math.pi / 2, math.pi))
    fit = fit_population(w, reward=reward, num_warmup=200, num_samples=300, num_chains=2, seed=0)
    post = fit.idata.posterior
    for name, truth in (("mu_pop", mu), ("sigma_pop", sigma)):
        lo, hi = np.quantile(post[name].values.ravel(), [0.05, 0.95])
        rhat = float(az.rhat(fit.idata, var_names=[name])[name])
        print(name, "90% interval", (round(lo, 3), round(hi, 3)), "truth", truth, "R-hat", round(rhat, 4))
        assert lo <= truth <= hi
        assert rhat <= 1.01
    assert int(fit.idata.sample_stats["diverging"].sum()) == 0
    assert post["alpha"].shape == (2, 300, 30)
    assert {"mean", "sd", "hdi_low", "hdi_high"} <= set(fit.windows.columns)
    idata, summary = fit
    assert "r_hat" in summary.columns


def test_cli_fit_reward_writes_loadable_json(tmp_path, capsys):
    from svo_infer.cli import main

    out = tmp_path / "reward.json"
    rc = main(["fit-reward", str(SAMPLE), "--out", str(out), "--epochs", "1", "--stride", "10", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "held-out" in text and "default" in text and "fitted" in text
    r = RewardModel.load(out)
    assert set(r.weights) == set(FEATURES)
