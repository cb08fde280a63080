"""Tests of the α(t) hidden Markov chain (svo_infer.temporal.hmm) against brute force and truth."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.stats import chisquare

import svo_infer as svo
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.temporal.hmm import (
    HMMKernel,
    alpha_grid,
    beta_forward_backward,
    discrete_hmm_log_likelihood,
    fit_rho,
    fit_rho_tau,
    forward_backward,
    sample_paths,
    summarise_marginals,
)
from svo_infer.temporal.updates import HMM, Moment

F64 = torch.float64


def _brute(grid, kernel, le, upto=None):
    """Enumerate all G^T paths: log evidence, smoothed and filtered masses of one track."""
    T, G = le.shape
    P = torch.tensor(list(itertools.product(range(G), repeat=T)))
    logM = kernel.matrix().log()
    lj = grid.log_prior[P[:, 0]] + sum(logM[P[:, t - 1], P[:, t]] for t in range(1, T))
    cum = torch.stack([le[t, P[:, t]] for t in range(T)], 0).cumsum(0)  # (T, paths)
    ev = torch.logsumexp(lj + cum[-1], 0)
    sm = torch.stack(
        [
            torch.zeros(G, dtype=F64).index_add(0, P[:, t], torch.softmax(lj + cum[-1], 0))
            for t in range(T)
        ]
    )
    fi = torch.stack(
        [
            torch.zeros(G, dtype=F64).index_add(0, P[:, t], torch.softmax(lj + cum[t], 0))
            for t in range(T)
        ]
    )
    return ev, fi, sm


@pytest.mark.parametrize("tau", [0.0, 0.5])
def test_forward_backward_equals_enumeration(tau):
    grid = alpha_grid(TruncatedNormal(0.2, 0.7, -math.pi / 2, math.pi), 5)
    kernel = HMMKernel(grid, 0.15, tau)
    gen = torch.Generator().manual_seed(1)
    path = sample_paths(kernel, 3, 6, gen)
    y = grid.points[path] + 0.4 * torch.randn(3, 6, generator=gen, dtype=F64)
    le = -0.5 * ((y[..., None] - grid.points) / 0.4) ** 2  # Gaussian log-likelihood table
    mask = torch.ones(3, 6, dtype=torch.bool)
    mask[2, 4:] = False  # a shorter track, padded
    post = forward_backward(le, kernel, mask)
    for b in range(3):
        T = int(mask[b].sum())
        ev, fi, sm = _brute(grid, kernel, le[b, :T])
        assert abs(float(post.loglik[b] - ev)) < 1e-8
        assert float((post.filtered[b, :T] - fi).abs().max()) < 1e-8
        assert float((post.smoothed[b, :T] - sm).abs().max()) < 1e-8
    assert torch.allclose(
        discrete_hmm_log_likelihood(le, kernel, mask), post.loglik, atol=1e-8, rtol=0
    )


def test_gaps_equal_missing_observations():
    """A gap of n steps (stride > 1) equals n − 1 steps with flat emissions."""
    grid = alpha_grid(None, 5, -1.0, 1.0)
    kernel = HMMKernel(grid, 0.2)
    le = torch.randn(2, 4, 5, generator=torch.Generator().manual_seed(3), dtype=F64)
    gaps = torch.tensor([[1, 3, 1, 2], [1, 1, 1, 1]])
    post = forward_backward(le, kernel, gaps=gaps)
    full = torch.zeros(1, 8, 5, dtype=F64)
    full[0, [0, 3, 4, 6]] = le[0]
    ref = forward_backward(full, kernel)
    assert abs(float(post.loglik[0] - ref.loglik[0])) < 1e-10
    assert torch.allclose(post.smoothed[0], ref.smoothed[0, [0, 3, 4, 6]], atol=1e-10)
    assert torch.allclose(
        discrete_hmm_log_likelihood(le, kernel, gaps=gaps), post.loglik, atol=1e-8
    )


def test_discrete_hmm_gradient_in_rho():
    grid = alpha_grid(None, 6, -1.0, 1.0)
    le = torch.randn(4, 7, 6, generator=torch.Generator().manual_seed(0), dtype=F64)
    rho = torch.tensor(0.3, dtype=F64, requires_grad=True)
    ll = discrete_hmm_log_likelihood(le, HMMKernel(grid, rho)).sum()
    (g,) = torch.autograd.grad(ll, rho)
    h = 1e-6
    num = (
        forward_backward(le, HMMKernel(grid, 0.3 + h)).loglik.sum()
        - forward_backward(le, HMMKernel(grid, 0.3 - h)).loglik.sum()
    ) / (2 * h)
    assert abs(float(g) - float(num)) < 1e-5


def test_discrete_hmm_gradient_in_tau():
    grid = alpha_grid(None, 12, -1.0, 1.0)
    le = torch.randn(3, 6, 12, generator=torch.Generator().manual_seed(2), dtype=F64)
    tau = torch.tensor(0.2, dtype=F64, requires_grad=True)
    (g,) = torch.autograd.grad(discrete_hmm_log_likelihood(le, HMMKernel(grid, 0.1, tau)).sum(), tau)
    h = 1e-6
    num = (
        forward_backward(le, HMMKernel(grid, 0.1, 0.2 + h)).loglik.sum()
        - forward_backward(le, HMMKernel(grid, 0.1, 0.2 - h)).loglik.sum()
    ) / (2 * h)
    assert abs(float(g) - float(num)) < 1e-5 and abs(float(g)) > 1e-3


def _simulate(rho, n_tracks, T, G, sigma, seed, tau=0.0):
    grid = alpha_grid(TruncatedNormal(0.3, 0.8, -math.pi / 2, math.pi), G)
    kernel = HMMKernel(grid, rho, tau)
    gen = torch.Generator().manual_seed(seed)
    path = sample_paths(kernel, n_tracks, T, gen)
    y = grid.points[path] + sigma * torch.randn(n_tracks, T, generator=gen, dtype=F64)
    le = -0.5 * ((y[..., None] - grid.points) / sigma) ** 2 - math.log(
        sigma * math.sqrt(2 * math.pi)
    )
    return grid, path, le


@pytest.mark.parametrize("rho", [0.03, 0.15])
def test_rho_learned_within_factor_two(rho):
    grid, _, le = _simulate(rho, 150, 40, 32, 0.4, seed=int(rho * 1000))
    fit = fit_rho(
        lambda r: float(forward_backward(le, HMMKernel(grid, r), smooth=False).loglik.sum())
    )
    assert rho / 2 < fit["rho"] < 2 * rho
    assert not fit["at_bound"]


@pytest.mark.parametrize("rho,tau", [(0.02, 0.05), (0.1, 0.12)])
def test_rho_and_tau_learned_within_factor_two(rho, tau):
    """Paths drawn from the stay/switch + random-walk kernel: (ρ, τ) by marginal likelihood
    (fit_rho_tau) within a factor 2 of the truth; the τ = 0 model scores worse."""
    grid, _, le = _simulate(rho, 120, 40, 64, 0.25, seed=int(tau * 1000), tau=tau)

    def ll(r, t):
        return float(forward_backward(le, HMMKernel(grid, r, t), smooth=False).loglik.sum())

    fit = fit_rho_tau(ll)
    assert rho / 2 < fit["rho"] < 2 * rho, fit
    assert tau / 2 < fit["tau"] < 2 * tau, fit
    assert not fit["at_bound"]
    assert fit["loglik"] > fit["profile"][0][2] + 5  # the profile's τ = 0 entry
    with pytest.raises(ValueError, match="increasing"):
        fit_rho_tau(ll, taus=(0.1, 0.05))


def test_sbc_smoothed_marginal_uniform():
    grid, path, le = _simulate(0.1, 2000, 15, 24, 0.5, seed=11)
    post = forward_backward(le, HMMKernel(grid, 0.1))
    gen = np.random.default_rng(0)
    t = gen.integers(0, 15, size=2000)
    p = post.smoothed[np.arange(2000), t].numpy()  # (n, G)
    s = path[np.arange(2000), t].numpy()
    cdf = np.cumsum(p, -1)
    below = np.where(s > 0, cdf[np.arange(2000), s - 1], 0.0)
    u = below + gen.uniform(size=2000) * p[np.arange(2000), s]  # randomised PIT of a discrete law
    counts = np.histogram(u, bins=10, range=(0, 1))[0]
    assert chisquare(counts).pvalue > 0.01
    # and the filtered marginal at the last step
    pf = post.filtered[:, -1].numpy()
    s = path[:, -1].numpy()
    cdf = np.cumsum(pf, -1)
    below = np.where(s > 0, cdf[np.arange(2000), s - 1], 0.0)
    u = below + gen.uniform(size=2000) * pf[np.arange(2000), s]
    assert chisquare(np.histogram(u, bins=10, range=(0, 1))[0]).pvalue > 0.01


def test_beta_quadrature_matches_dense_integral():
    """One β per track: the two-stage log-β quadrature equals a dense β integral."""
    grid = alpha_grid(None, 5, -1.0, 1.0)
    kernel = HMMKernel(grid, 0.2)
    gen = torch.Generator().manual_seed(5)
    B, T = 2, 12
    Q = -torch.rand(B, T, 5, generator=gen, dtype=F64) * 3
    L = torch.randn(B, T, 5, generator=gen, dtype=F64)
    dof = torch.ones(B, T, dtype=F64)
    rat = svo.RationalityPrior(2.0, 2.0)
    out = beta_forward_backward(Q, L, dof, kernel, rat, n_beta=48)
    beta = torch.linspace(1e-4, 12, 20001, dtype=F64)
    lls, sms = [], []
    for b_ in beta[::10]:  # dense trapezoid on β (coarser for the marginals)
        le = b_ * Q + 0.5 * torch.log(b_) + 0.5 * L - 0.5 * math.log(2 * math.pi)
        p = forward_backward(le, kernel)
        lls.append(p.loglik)
        sms.append(p.smoothed)
    bb = beta[::10]
    lw = torch.stack(lls, -1) + torch.distributions.Gamma(2.0, 2.0).log_prob(bb)
    ref = torch.logsumexp(lw, -1) + math.log(float(bb[1] - bb[0]))
    assert torch.allclose(out["loglik"], ref, atol=1e-4)
    w = torch.softmax(lw, -1)
    sm = (w[:, None, None, :] * torch.stack(sms, -1)).sum(-1)
    assert float((out["smoothed"] - sm).abs().max()) < 1e-4


def test_beta_quadrature_emission_cache_changes_nothing():
    """A ρ search shares one emission cache: every output equals the uncached call's, exactly,
    for each kernel (the β-node emissions and the PITs' χ² CDFs do not depend on it); stage 1's
    entry is reused."""
    grid = alpha_grid(None, 7, -1.0, 1.0)
    gen = torch.Generator().manual_seed(6)
    B, T = 3, 10
    Q = -torch.rand(B, T, 7, generator=gen, dtype=F64) * 3
    L = torch.randn(B, T, 7, generator=gen, dtype=F64)
    dof = torch.ones(B, T, dtype=F64)
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[2, 7:] = False
    rat = svo.RationalityPrior(2.0, 2.0)
    cache: dict = {}
    for rho in (0.05, 0.2, 0.05, 0.6):
        kernel = HMMKernel(grid, rho)
        plain = beta_forward_backward(Q, L, dof, kernel, rat, mask, n_beta=24, pit=True)
        cached = beta_forward_backward(Q, L, dof, kernel, rat, mask, n_beta=24, pit=True, cache=cache)
        for key in ("filtered", "smoothed", "loglik", "cum_loglik", "beta_mean", "beta_sd", "pit"):
            assert torch.equal(plain[key], cached[key]), (rho, key)
    assert set(cache) == {"stage1", "stage2", "pit"}
    first = cache["stage1"][1]
    beta_forward_backward(Q, L, dof, HMMKernel(grid, 0.3), rat, mask, n_beta=24, cache=cache)
    assert cache["stage1"][1] is first  # reused, not recomputed


def test_summaries_hdi_set_and_modes():
    grid = alpha_grid(None, 201, -1.0, 1.0)
    a = grid.points
    dens = 0.6 * torch.exp(-0.5 * ((a + 0.5) / 0.08) ** 2) + 0.4 * torch.exp(
        -0.5 * ((a - 0.5) / 0.08) ** 2
    )
    mass = (dens * grid.weights)[None]
    s = summarise_marginals(mass, grid, 0.9, 0.1)
    assert s["n_modes"][0] == 2 and s["hdi_n"][0] == 2
    assert np.allclose(s["mode_points"][0], [-0.5, 0.5], atol=0.011)
    assert np.allclose(s["mode_masses"][0], [0.6, 0.4], atol=0.01)
    assert "∪" in s["hdi_set"][0]
    assert s["hdi_low"][0] < -0.6 and s["hdi_high"][0] > 0.6
    assert abs(s["mean"][0] - (-0.1)) < 0.01


@pytest.fixture(scope="module")
def merge_tracks():
    return svo.resample(svo.read_tracks(svo.sample_data_path("merge/ngsim_merge.txt")), hz=5)


def _spec(**kw):
    reward = svo.RewardModel.load(svo.sample_data_path("merge/reward.json"))
    return svo.LikelihoodSpec(reward=reward, actions="longitudinal", scoring="first-action", **kw)


def test_track_hmm_on_merge(merge_tracks, tmp_path):
    res = svo.track(
        merge_tracks, [2, 1], update=HMM(grid_size=96), likelihood=_spec(), progress=False
    )
    t = res.table
    assert list(pd_unique(t["vehicle_id"])) == [2, 1]
    assert (t.groupby("vehicle_id")["step"].diff().dropna() == 1).all()
    for k in (
        "mean",
        "sd",
        "map",
        "hdi_low",
        "hdi_high",
        "hdi_set",
        "modes",
        "filt_mean",
        "filt_hdi_set",
    ):
        assert k in t.columns
    assert 1e-6 <= t.attrs["rho"] <= 0.5 and set(t.attrs["loglik"]) == {
        "ngsim_merge/2",
        "ngsim_merge/1",
    }
    m = res.marginals
    assert m["smoothed"].shape == (len(t), 96) and m["filtered"].shape == (len(t), 96)
    assert np.allclose((m["smoothed"] * m["weights"]).sum(-1), 1.0)
    assert np.allclose((m["smoothed"] * m["weights"]) @ m["grid"], t["mean"].to_numpy())
    assert len(res.posterior) == len(t) and res.step(0) is not None
    # the last step's filtered marginal is the smoothed one
    last = t.groupby("vehicle_id").tail(1).index
    assert np.allclose(m["filtered"][last], m["smoothed"][last])
    # given ρ: same rows, same attrs
    res2 = svo.track(
        merge_tracks,
        [2],
        update=HMM(rho=0.05, tau=0.02, grid_size=96),
        likelihood=_spec(),
        progress=False,
    )
    assert res2.table.attrs["rho"] == 0.05 and res2.table.attrs["tau"] == 0.02
    from svo_infer.analysis.plots import plot_svo_heatmap

    fig = plot_svo_heatmap(res, path=tmp_path / "heat.png")
    assert (tmp_path / "heat.png").stat().st_size > 1000
    assert len(fig.axes) >= 2


def test_track_hmm_with_rationality(merge_tracks):
    res = svo.track(
        merge_tracks,
        [2],
        update=HMM(rho=0.05, grid_size=64),
        likelihood=_spec(rationality=svo.RationalityPrior()),
        progress=False,
    )
    t = res.table
    assert (t["beta_mean"] > 0).all() and np.isfinite(t.attrs["loglik_total"])


def _switch_time(res, vid, threshold=math.pi / 2):
    """The time of the scored action after which the smoothed P(α > threshold) stays < 0.5."""
    t, m = res.table, res.marginals
    rows = np.flatnonzero(t["vehicle_id"].to_numpy() == vid)
    p_high = (m["smoothed"][rows] * m["weights"] * (m["grid"] > threshold)).sum(-1)
    ta = t["t_action"].to_numpy()[rows]
    k = len(ta)
    while k > 0 and p_high[k - 1] < 0.5:
        k -= 1
    return float(ta[k]) if k < len(ta) else math.nan, ta, p_high


def _first_change(truth, vid, col):
    g = truth[truth["vehicle_id"] == vid].sort_values("t")
    return float(g["t"][g[col].diff().fillna(0) != 0].min())


def test_merge_yielding_phase_and_switch_found_by_the_smoother(merge_tracks):
    """The HMM with each step's tastes integrated separately (``tastes="step"``; the default
    ``"regime"`` is tested in test_hmm_regimes.py). The bundled merge (the target yields with
    α = 3π/4, then α = π/8 from t = 6 s): the smoother reads the yielding phase above π/2 and
    finds its end. Its drivers execute each plan
    for 14 steps (commit = 14), so the behaviour changes at the first plan drawn after the switch
    (``alpha_plan``, 8.4 s): the smoothed switch is within 1.5 s of that, and 2 s after the
    preference switch (the receding-horizon model's misspecification here, docs/model.md). With
    receding-horizon drivers and the safety layer (the simulator's defaults; the model's own
    assumption) it is within 1.5 s of the switch and the yielding driver reads above π/8."""
    from svo_infer.data import resample
    from svo_infer.sim import merge

    truth = pd.read_csv(svo.sample_data_path("merge/truth.csv"))
    res = svo.track(merge_tracks, [2, 1], likelihood=_spec(), update=HMM(tastes="step"), progress=False)
    assert (res.table["update"] == "hmm").all()
    ts, ta, p_high = _switch_time(res, 1)
    plan = _first_change(truth, 1, "alpha_plan")
    pref = _first_change(truth, 1, "alpha")
    assert (pref, plan) == (6.0, 8.4)
    assert abs(ts - plan) <= 1.5, (ts, plan)
    assert (p_high[ta < pref - 0.5] > 0.9).all()  # the yielding phase: confidently above π/2
    assert (p_high[ta > plan + 1.0] < 0.1).all()
    # the simulator's defaults for drivers: receding horizon (commit=1) and the safety layer on
    tr, tru = merge(seed=1, commit=1, safety_params=None)
    res1 = svo.track(resample(tr, hz=5), [1], likelihood=_spec(), update=HMM(tastes="step"), progress=False)
    ts1, ta1, _ = _switch_time(res1, 1)
    switch = _first_change(tru, 1, "alpha")
    assert abs(ts1 - switch) <= 1.5, ts1
    yielding = res1.table[ta1 < switch - 0.5]
    assert (yielding["hdi_low"] > math.pi / 8).all()  # reads above π/8 while it yields


def test_update_paper_is_moment_with_every_window_counted(merge_tracks):
    spec = _spec().replace(scoring="window")
    a = svo.track(merge_tracks, [1], update="paper", likelihood=spec, progress=False).table
    b = svo.track(merge_tracks, [1], update=Moment(overlap="count"), likelihood=spec, progress=False).table
    assert (a["update"] == "paper").all() and (a["overlap"] == "count").all()
    assert np.allclose(a["mean"], b["mean"], atol=1e-12) and np.allclose(a["sd"], b["sd"], atol=1e-12)
    with pytest.raises(ValueError, match="update='paper' scores whole windows"):
        svo.track(merge_tracks, [1], update="paper", likelihood=_spec(), progress=False)


def test_track_hmm_rejects_window_scoring(merge_tracks):
    spec = _spec().replace(scoring="window")
    with pytest.raises(ValueError, match="first-action"):
        svo.track(merge_tracks, [2], update="hmm", likelihood=spec, progress=False)


def pd_unique(s):
    import pandas as pd

    return pd.unique(s)


def test_parse_hdi_set_round_trips_the_table_strings():
    from svo_infer.temporal.hmm import parse_hdi_set

    grid = alpha_grid(None, 200, -1.5, 3.0)
    g = grid.points
    mass = (torch.exp(-0.5 * ((g + 0.8) / 0.1) ** 2) + torch.exp(-0.5 * ((g - 1.5) / 0.1) ** 2)) * grid.weights
    s = summarise_marginals(mass[None], grid, 0.9)
    iv = parse_hdi_set(s["hdi_set"][0])
    assert len(iv) == s["hdi_n"][0] == 2
    assert iv[0][0] == pytest.approx(s["hdi_low"][0], abs=1e-3) and iv[-1][1] == pytest.approx(s["hdi_high"][0], abs=1e-3)
    assert iv[0][1] < 0 < 1 < iv[1][0]
    with pytest.raises(ValueError, match="not an HDI set"):
        parse_hdi_set("0.1 to 0.2")


def test_track_hmm_respects_a_restricted_support():
    """effort 0.5 (−H(α) not positive definite on part of the support): the HMM's marginals are
    0 where the law does not exist, and track warns."""
    from _windows import synthetic_windows

    w = synthetic_windows(3, seed=0)
    spec = svo.LikelihoodSpec(reward=svo.RewardModel(weights={"effort": 0.5}), scoring="first-action")
    lik = spec.build(w)
    iv = lik.support_intervals()
    with pytest.warns(UserWarning, match="support is\\s+restricted|support is restricted"):
        res = svo.track_windows(w, likelihood=spec, update=HMM(rho=0.05), progress=False)
    m = res.marginals
    assert (res.table["update"] == "hmm").all()
    for r in range(len(res.table)):
        i = int(np.flatnonzero(np.asarray(w.ids()) == res.table["recording"].iloc[r] + "/"
                               + str(res.table["vehicle_id"].iloc[r]) + "@"
                               + f"{res.table['start_frame'].iloc[r]}-{res.table['end_frame'].iloc[r]}")[0])
        inside = np.zeros(len(m["grid"]), bool)
        for a, b in iv[i]:
            inside |= (m["grid"] >= a - 1e-9) & (m["grid"] <= b + 1e-9)
        assert not inside.all()  # something was excluded
        assert (m["smoothed"][r][~inside] == 0).all()


@pytest.mark.slow
def test_hmm_beats_forget_on_switching_merges():
    """8 receding-horizon merges whose target redraws α once (as benchmarks/bench_switching.py
    --scenario merge, its first 8): the smoothed HMM is calibrated and beats forget + share by
    ≥ 0.2 nats per step at the truth, with a lower RMSE (docs/model.md)."""
    from svo_infer.data import resample
    from svo_infer.sim import MERGE_TARGET, alpha_at, merge, merge_reward

    rng = np.random.default_rng(7)
    parts, sched = [], {}
    for j in range(8):
        a1, a2 = rng.uniform(-math.pi / 4, 3 * math.pi / 4, 2)
        ts = float(np.round(rng.uniform(4.0, 10.0) / 0.2) * 0.2)
        s = [(0.0, float(a1)), (ts, float(a2))]
        tr, _ = merge(seed=100 + j, commit=1, safety_params=None, target_alpha=s, recording=f"merge{j}")
        parts.append(svo.windows(resample(tr, hz=5), vehicle_id=[MERGE_TARGET], stride=1))
        sched[f"merge{j}"] = s
    wins = svo.Windows.concat(parts)
    win = svo.LikelihoodSpec(reward=merge_reward(), actions="longitudinal")
    scores = {}
    for name, kw in (("forget", dict(update="forget", likelihood=win)),
                     ("hmm", dict(likelihood=win.replace(scoring="first-action")))):
        res = svo.track_windows(wins, progress=False, **kw)
        t = res.table
        tcol = t["t_action"] if "t_action" in t else t["t_end"]
        truth = np.array([float(alpha_at(sched[r], np.array([x]))[0]) for r, x in zip(t["recording"], tcol, strict=True)])
        if res.marginals is not None:
            g, d = res.marginals["grid"], res.marginals["smoothed"]
            ls = np.mean([np.log(max(np.interp(a, g, di), 1e-12)) for a, di in zip(truth, d, strict=True)])
        else:
            g, d = res.posterior.grid
            ls = np.mean([np.log(max(np.interp(a, gi, di), 1e-12)) for a, gi, di in zip(truth, g, d, strict=True)])
        cov = float(((t["hdi_low"] <= truth) & (truth <= t["hdi_high"])).mean())
        scores[name] = (cov, ls, float(np.sqrt(((t["mean"] - truth) ** 2).mean())))
    (_, lf, rf), (ch, lh, rh) = scores["forget"], scores["hmm"]
    assert 0.8 <= ch <= 0.97, scores
    assert lh >= lf + 0.2 and rh < rf, scores
