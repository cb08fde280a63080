"""Reward learning (marginal likelihood), temporal attention, population model, CLI fit-reward."""

from __future__ import annotations

import math
from pathlib import Path

import arviz as az
import numpy as np
import pytest
import torch
from _windows import laplace_windows, synthetic_windows

from svo_infer.infer.estimate import estimate
from svo_infer.infer.samplers import NUTS, Grid
from svo_infer.model.attention import TemporalAttention
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.likelihood import LikelihoodSpec, laplace_at_nodes, laplace_log_likelihood
from svo_infer.model.priors import default_prior
from svo_infer.model.reward import RewardModel, default_weights
from svo_infer.workflows.population import fit_population
from svo_infer.workflows.reward_learning import (
    _Derivs,
    _quadrature,
    fit_reward,
    learning_spec,
    marginal_log_likelihood,
)

SAMPLE = Path(__file__).resolve().parents[2] / "svo_infer" / "sample_data" / "highd" / "01_tracks.csv"
TRUE_W = {**default_weights(), "speed": 2 * default_weights()["speed"], "proximity": 0.5 * default_weights()["proximity"]}
# Identifiable on these synthetic contexts (see the report): effort is fixed (scale), accel is
# collinear with effort, headway / lane_change are rarely active here → held at their truth.
LEARN = ("speed", "lateral", "jerk", "proximity")
# Stated tolerances; measured on this seed (240 train windows): speed −1.7 %, lateral +1.1 %,
# proximity +25.6 %, jerk +47.7 % (jerk's curvature is ~5 % of effort's: weakly identified).
REL_TOL = {"speed": 0.10, "lateral": 0.15, "jerk": 0.60, "proximity": 0.35}


def _site(n, reward, seed, prior=None, step_weights_of=None):
    """n synthetic windows with α drawn from ``prior`` and actions from the model; per-step
    weights ``step_weights_of(base)`` (None: w_t = 1). Returns (windows, alpha, weights)."""
    base = synthetic_windows(n, seed=seed)
    g = torch.Generator().manual_seed(seed)
    prior = prior or default_prior()
    alpha = prior.icdf(torch.rand(n, generator=g, dtype=torch.float64))
    sw = None if step_weights_of is None else step_weights_of(base)
    return laplace_windows(base, alpha, reward=reward, seed=seed, step_weights=sw), alpha, sw


@pytest.fixture(scope="module")
def recovery():
    w, _, _ = _site(300, RewardModel(weights=TRUE_W), seed=1)
    tr, va = w[np.arange(240)], w[np.arange(240, 300)]
    start = RewardModel(weights={k: v for k, v in TRUE_W.items() if k not in LEARN})  # defaults for LEARN
    res = fit_reward(tr, va, reward=start, learn=LEARN, optimizer="lbfgs", epochs=3, patience=1, grid_size=32,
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
    ll_fast, _ = laplace_at_nodes(D.groups(torch.exp(eta)), nodes)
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
                        epochs=2, patience=1, grid_size=32, progress=False, lbfgs_iter=8)
    w = res_on.step_weights(va)
    T = va.horizon - 1
    assert w.shape == (len(va), T)
    assert torch.isfinite(w).all() and (w > 0).all()
    torch.testing.assert_close(w.sum(-1), torch.full((len(va),), float(T), dtype=torch.float64))
    off = float(marginal_log_likelihood(va, reward=res_off.reward, grid_size=32).mean())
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


def _attention_site(step_weights_of, n=300, seed=5):
    """Train/val/test windows drawn from the model with per-step weights ``step_weights_of(base)``."""
    w, _, w_true = _site(n + 200, RewardModel(), seed, step_weights_of=step_weights_of)
    parts = [np.arange(n), np.arange(n, n + 100), np.arange(n + 100, n + 200)]
    return [w[p] for p in parts], (None if w_true is None else w_true[parts[2]])


def _attention_gain(parts, inputs):
    """Held-out (test split) marginal loglik per window: (reward only, reward + attention, fit)."""
    tr, va, te = parts
    learn = ("speed", "jerk", "lateral", "proximity")
    off = fit_reward(tr, va, reward=RewardModel(), learn=learn, optimizer="lbfgs", epochs=3, patience=1, grid_size=32,
                     progress=False)  # the paper's feature set: the one the windows were drawn with
    on = fit_reward(tr, va, reward=off.reward, learn=learn, attention=TemporalAttention(inputs=inputs),
                    epochs=20, patience=5, grid_size=32, progress=False, batch_size=100, lr=0.01)
    ll_off = float(marginal_log_likelihood(te, reward=off.reward, grid_size=32).mean())
    ll_on = float(marginal_log_likelihood(te, likelihood=on.likelihood, grid_size=32).mean())
    return ll_off, ll_on, on


@pytest.mark.slow
def test_context_attention_learns_context_weights_and_no_gain_without_them(capsys):
    """Truth in both directions. Drawn with weights w*_t = T softmax(−|z_t|) of the distance to the
    nearest neighbour (z: the normalised context feature), the learned attention gains held-out
    likelihood and its weights correlate with w*; drawn with w_t = 1, it gains nothing."""
    T = 14

    def w_context(base):
        z = TemporalAttention().features(base)[:, 1:, 0]
        return T * torch.softmax(-z.abs(), -1)

    parts, w_star = _attention_site(w_context)
    off, on, fit = _attention_gain(parts, "context")
    w = fit.step_weights(parts[2]).detach()
    corr = float(np.corrcoef(w.numpy().ravel(), w_star.numpy().ravel())[0, 1])
    truth = float(marginal_log_likelihood(parts[2], reward=RewardModel(), grid_size=32, step_weights=w_star).mean())
    parts1, _ = _attention_site(None)
    off1, on1, _ = _attention_gain(parts1, "context")
    with capsys.disabled():
        print(f"\ncontext attention, data with context weights: held-out loglik/window off {off:.3f}, on "
              f"{on:.3f} (true weights {truth:.3f}); corr(w, w*) {corr:.2f}. Data with w = 1: off "
              f"{off1:.4f}, on {on1:.4f}")
    assert on > off + 0.3
    assert corr > 0.3
    assert abs(on1 - off1) < 0.05


@pytest.mark.slow
def test_trajectory_attention_inflates_likelihood_on_unweighted_data():
    """The paper's inputs (the ego's own trajectory) make the weights depend on the scored actions,
    so the weighted likelihood is no longer a density: on w = 1 data it "gains" far more than any
    real re-weighting could (≤ 0 in expectation). This is why ``inputs="context"`` is the default."""
    parts, _ = _attention_site(None)
    off, on, _ = _attention_gain(parts, "trajectory")
    assert on > off + 0.3, (off, on)


def test_attention_inputs_validated_and_saved():
    with pytest.raises(ValueError, match="inputs must be one of"):
        TemporalAttention(inputs="ego")
    att = TemporalAttention(inputs="trajectory")
    assert TemporalAttention.from_json(att.state_json()).inputs == "trajectory"
    w = synthetic_windows(3, seed=0)
    f = TemporalAttention().features(w)
    assert f.shape == (3, 15, 4) and torch.isfinite(f).all()
    from dataclasses import replace

    lone = replace(w, neighbour_mask=torch.zeros_like(w.neighbour_mask))
    assert torch.equal(TemporalAttention().features(lone), torch.zeros(3, 15, 4, dtype=torch.float64))


@pytest.mark.statistical
def test_fit_reward_learns_discount():
    """learn_gamma=True recovers the discount the windows were drawn with (γ* = 0.8, start 0.95)."""
    n = 240
    w, _, _ = _site(n + 60, RewardModel(gamma=0.8), seed=7)
    res = fit_reward(w[np.arange(n)], w[np.arange(n, n + 60)], reward=RewardModel(gamma=0.95),
                     learn=("speed", "lateral"), learn_gamma=True, optimizer="lbfgs", epochs=3, patience=1,
                     grid_size=32, progress=False)
    assert res.reward.gamma == pytest.approx(0.8, abs=0.02)
    assert res.val_loglik_fitted > res.val_loglik_default
    assert "gamma" in res.history.columns


def test_reward_json_round_trip_and_estimate(recovery, tmp_path):
    res, _, va = recovery
    p = tmp_path / "reward.json"
    res.reward.save(p)
    back = RewardModel.load(p)
    assert back.weights == pytest.approx(res.reward.weights) and back.gamma == res.reward.gamma
    assert "pickle" not in p.read_text()
    post = estimate(va[np.arange(4)], reward=back, sampler=Grid(num_samples=20, num_chains=1),
                    progress=False, warn=False)
    assert np.isfinite(post.mean).all()


@pytest.mark.statistical
def test_population_recovers_mu_sigma(informative_reward):
    mu, sigma = 0.5, 0.35
    reward = informative_reward  # the 10× reward: informative windows
    w, _, _ = _site(30, reward, seed=3, prior=TruncatedNormal(mu, sigma, -math.pi / 2, math.pi))
    # 4 chains (the project's default): with 2 × 300 draws R-hat itself is too noisy to judge at
    # 1.01 (a clean-clone run gave 1.0108 on a correct fit); one torch thread: NUTS trajectories
    # are chaotic and multi-threaded reductions made the draws differ between runs
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        spec = LikelihoodSpec(reward=reward, scoring="window", rationality=None, nuisance=None)  # the model the windows were drawn from
        fit = fit_population(w, likelihood=spec, sampler=NUTS(num_warmup=200, num_samples=300, num_chains=4), seed=0)
    finally:
        torch.set_num_threads(threads)
    post = fit.idata.posterior
    for name, truth in (("mu_pop", mu), ("sigma_pop", sigma)):
        lo, hi = np.quantile(post[name].values.ravel(), [0.05, 0.95])
        rhat = float(az.rhat(fit.idata, var_names=[name])[name])
        print(name, "90% interval", (round(lo, 3), round(hi, 3)), "truth", truth, "R-hat", round(rhat, 4))
        assert lo <= truth <= hi
        assert rhat <= 1.01
    assert int(fit.idata.sample_stats["diverging"].sum()) == 0
    assert post["alpha"].shape == (4, 300, 30)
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
    assert set(r.weights) == set(RewardModel.response().feature_names)  # the default model's reward


@pytest.mark.parametrize("actions", ["both", "longitudinal"])
def test_one_likelihood_for_learning_and_estimation(actions):
    """marginal_log_likelihood (the learning path) integrates the same likelihood that
    estimate uses (LikelihoodSpec.build(...).log_prob), for every scored-action set; and a
    reward can be learned under actions="longitudinal" (the likelihood make demo uses)."""
    from _windows import synthetic_windows

    w = synthetic_windows(5, seed=7)
    spec = learning_spec(LikelihoodSpec(actions=actions))  # demo, window scoring, β = 1: what learning uses
    prior = default_prior()
    nodes, logw = _quadrature(prior, 48)
    ll = spec.build(w).log_prob(nodes[:, None].expand(-1, len(w)))
    ref = torch.logsumexp(ll + logw[:, None], 0)
    got = marginal_log_likelihood(w, likelihood=spec, grid_size=48)
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-8)
    if actions == "longitudinal":
        both = marginal_log_likelihood(w, grid_size=48)
        assert (got - both).abs().max() > 0.5  # the lateral entries are not scored
        res = fit_reward(w[np.arange(4)], w[np.arange(4, 5)], likelihood=spec, learn=("speed",), epochs=2,
                         grid_size=16, progress=False)
        assert res.likelihood.actions == "longitudinal" and res.likelihood.reward is res.reward


def test_fit_reward_reports_intervals_and_bounds(recovery):
    """90 % intervals from the Laplace approximation in log θ: finite, around the fitted value,
    wider for the weakly identified jerk than for speed; weights that hit their bound are named."""
    res, tr, va = recovery
    iv = res.intervals.set_index("feature")
    print(iv.assign(truth=[TRUE_W[k] for k in iv.index]).round(3).to_string())
    assert list(iv.index) == [k for k in res.reward.weights if k in LEARN]
    assert ((iv["low_90"] < iv["weight"]) & (iv["weight"] < iv["high_90"])).all()
    assert iv.loc["jerk", "sd_log"] > iv.loc["speed", "sd_log"]
    with pytest.warns(UserWarning, match="at their bound"):
        tight = fit_reward(tr, va, reward=RewardModel(), learn=("speed",), weight_bounds=(0.9, 1.1), optimizer="lbfgs",
                           epochs=2,
                           patience=1, grid_size=16, progress=False)
    assert tight.extra["at_bound"] == ["speed"]  # the truth is 2× the start
    assert tight.reward.weights["speed"] == pytest.approx(1.1 * default_weights()["speed"])


def test_smoothed_positions_keep_jerk_and_accel_unlearned(recovery):
    """Positions smoothed over more than 3 window steps (NGSIM's 2.1 s): jerk is not learned
    (it would fit the filter), with a warning; at 0.4 s it is."""
    _, tr, va = recovery
    kw = dict(reward=RewardModel(), learn=("speed", "jerk"), optimizer="lbfgs", epochs=2, patience=1, grid_size=16,
              progress=False)
    with pytest.warns(UserWarning, match=r"not learning \['jerk'\].*smoothed over 2.1 s"):
        res = fit_reward(tr, va, smoothing_s=2.1, **kw)
    assert res.extra["not_learned_smoothing"] == ["jerk"]
    assert res.reward.weights["jerk"] == default_weights()["jerk"]
    assert res.reward.weights["speed"] != default_weights()["speed"]
    free = fit_reward(tr, va, smoothing_s=0.4, **kw)
    assert free.extra["not_learned_smoothing"] == [] and free.reward.weights["jerk"] != default_weights()["jerk"]
    with pytest.raises(ValueError, match="smoothing_s"):
        fit_reward(tr, va, smoothing_s=-1.0, **kw)
