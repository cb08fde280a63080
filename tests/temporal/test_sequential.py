"""Sequential updates along tracks (svo_infer.temporal.sequential): exactness, moment matching, and
following an SVO switch with forgetting while the exact product lags."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from _windows import synthetic_windows

from svo_infer.data import DataError
from svo_infer.infer.grid import grid_posterior
from svo_infer.infer.samplers import HMC, NUTS, Grid
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.likelihood import LikelihoodSpec
from svo_infer.model.priors import default_prior
from svo_infer.model.reward import RewardModel
from svo_infer.temporal.sequential import TrackResult, track, track_windows
from svo_infer.temporal.updates import HMM, Exact, Forget

OLD, NEW = 3 * math.pi / 4, math.pi / 8
K = 60  # windows per vehicle; α switches after K/2
# The model these windows are drawn from — whole windows, β = 1, the paper's feature set (the first
# release's default): the update rules are tested on data of their own likelihood. The default
# model (first-action, β inferred, censoring) is tested on its own drivers in tests/temporal/test_hmm.py,
# tests/statistical/test_rationality.py and tests/statistical/test_caution.py.
WINDOW_MODEL = LikelihoodSpec(reward=RewardModel(), laplace="demo", rationality=None, scoring="window", nuisance=None)


def _draw(base, alpha, seed, source="planner"):
    """Windows whose actions are drawn from the model at α: by the simulator's MaxEnt planner
    (``source="planner"``: Newton toward u*(α), then u ~ N(u*, (−H)⁻¹)) or by the test
    helper ``laplace_windows`` (exact optimum, then the same Gaussian)."""
    if source == "laplace":
        from _windows import laplace_windows

        return laplace_windows(base, torch.as_tensor(alpha), seed=seed)
    from svo_infer.data.dynamics import rollout
    from svo_infer.model.reward import RewardModel
    from svo_infer.sim.planner import maxent_plan

    g = torch.Generator().manual_seed(seed)
    u, _, _ = maxent_plan(RewardModel(), base, torch.as_tensor(alpha), newton_steps=8,
                          generator=g, free_lateral=True)
    s0 = base.states[:, 0]
    states = torch.cat([s0[:, None], rollout(s0, u, base.dt)], 1)  # the exact rollout of u
    return replace(base, states=states, actions=u.reshape(len(base), -1, 2).clone(),
                   residual=torch.zeros(len(base), dtype=torch.float64))


def _series(alphas_per_vehicle, seed=1, source="planner", draw_seed=None):
    """One sequence of windows per vehicle (ids 1, 2, ...). The windows are independent draws,
    so they are labelled as consecutive NON-overlapping windows (starts 0, 14, 28, ...; the
    ``share`` overlap rule then weights every window 1)."""
    n = sum(len(a) for a in alphas_per_vehicle)
    alpha = np.concatenate(alphas_per_vehicle)
    w = _draw(synthetic_windows(n=n, seed=seed), alpha, seed if draw_seed is None else draw_seed, source)
    vid = np.concatenate([np.full(len(a), i + 1) for i, a in enumerate(alphas_per_vehicle)])
    k = 14 * np.concatenate([np.arange(len(a)) for a in alphas_per_vehicle])
    return replace(w, vehicle_id=vid, start_frame=k, end_frame=k + 14, t_end=(k + 14) * 0.2), alpha


@pytest.fixture(scope="module")
def switching():
    a1 = np.r_[np.full(K // 2, OLD), np.full(K // 2, NEW)]
    a2 = np.r_[np.full(K // 2, NEW), np.full(K // 2, OLD)]
    return _series([a1, a2], seed=1, draw_seed=0)


# --------------------------------------------------------------- (a) exact = batch
def test_exact_grid_equals_batch_posterior():
    w, _ = _series([np.full(6, OLD), np.full(4, NEW)], seed=3)
    prior = default_prior()
    spec = WINDOW_MODEL.replace(degree=32)  # interpolation error ≈ 1e-11 nats: the test is of the update's algebra
    tab = track_windows(w, update="exact", likelihood=spec, progress=False).table
    like = spec.build(w, low=float(prior.low), high=float(prior.high))
    for v, n in ((1, 6), (2, 4)):
        sel = np.flatnonzero(w.vehicle_id == v)
        for k in range(n):
            idx = sel[: k + 1]

            def batch_loglik(a, with_grad=False, idx=idx):  # Σ_j log L_j, each evaluated directly
                return like.log_prob(a.reshape(-1)[:, None].expand(-1, len(w)))[:, idx].sum(-1).reshape(a.shape)

            p = TruncatedNormal(*(getattr(prior, c).reshape(1) for c in ("loc", "scale", "low", "high")))
            _, _, mean, sd = grid_posterior(batch_loglik, p, 512)
            row = tab[(tab.vehicle_id == v) & (tab.step == k)].iloc[0]
            assert row["mean"] == pytest.approx(float(mean[0]), abs=1e-8)
            assert row["sd"] == pytest.approx(float(sd[0]), abs=1e-8)


# --------------------------------------------------------------- (b) moment matching
def test_moment_prior_matches_previous_posterior():
    w, _ = _series([np.full(5, OLD), np.full(5, NEW)], seed=4)
    tab = track_windows(w, update="moment", progress=False).table
    for v in (1, 2):
        t = tab[tab.vehicle_id == v].sort_values("step")
        for k in range(1, len(t)):
            prev, cur = t.iloc[k - 1], t.iloc[k]
            tn = TruncatedNormal(torch.tensor(cur.prior_loc), torch.tensor(cur.prior_scale),
                                 torch.tensor(-math.pi / 2), torch.tensor(math.pi))
            # to the moment fit's own tolerance (relative residual < 1e-7 of the sd / variance)
            assert float(tn.mean) == pytest.approx(prev["mean"], abs=1e-7 * prev["sd"])
            assert float(tn.variance) == pytest.approx(prev["sd"] ** 2, rel=1e-7)


def test_moment_hmc_within_mcse():
    w, _ = _series([np.full(3, OLD)], seed=5)
    tab = track_windows(w, update="moment", sampler=HMC(num_warmup=100, num_samples=200),
                        progress=False).table
    for k in range(1, 3):
        prev, cur = tab.iloc[k - 1], tab.iloc[k]
        tn = TruncatedNormal(torch.tensor(cur.prior_loc), torch.tensor(cur.prior_scale),
                             torch.tensor(-math.pi / 2), torch.tensor(math.pi))
        assert float(tn.mean) == pytest.approx(prev["mean"], abs=1e-7)  # the draws' own moments
        assert abs(float(tn.mean) - prev["mean"]) <= 4 * prev["mcse_mean"]


# --------------------------------------------------------------- (c) following a switch
def _settling(inside, switch):
    """Windows after the switch until the truth is inside the band for good (runs of ≥ 5)."""
    after = inside[switch:]
    for s in range(len(after)):
        if after[s:s + 5].all():
            return s
    return len(after)


def test_forget_follows_switch_and_exact_lags(switching, capsys):
    w, truth = switching
    sw = K // 2
    f = track_windows(w, update="forget", likelihood=WINDOW_MODEL, progress=False).table
    e = track_windows(w, update="exact", likelihood=WINDOW_MODEL, progress=False).table
    report = []
    for v in (1, 2):
        fm, em = f[f.vehicle_id == v], e[e.vehicle_id == v]
        tv = truth[w.vehicle_id == v]
        inside = ((fm.hdi_low <= tv) & (tv <= fm.hdi_high)).to_numpy()
        settle = _settling(inside, sw)
        cover_after = inside[sw + settle:].mean()
        cover_before = inside[5:sw].mean()
        old, new = tv[0], tv[-1]
        e_after = em["mean"].to_numpy()[sw:sw + 15]
        f_after = fm["mean"].to_numpy()[sw + 15]
        # exact: 15 windows after the switch its mean is still nearer the old α than the new
        e_lag = int(np.argmax(np.abs(em["mean"].to_numpy()[sw:] - new) < np.abs(em["mean"].to_numpy()[sw:] - old))) \
            if (np.abs(em["mean"].to_numpy()[sw:] - new) < np.abs(em["mean"].to_numpy()[sw:] - old)).any() else K - sw
        f_lag = int(np.argmax(np.abs(fm["mean"].to_numpy()[sw:] - new) < np.abs(fm["mean"].to_numpy()[sw:] - old)))
        report.append(f"vehicle {v}: settling {settle} windows, coverage after settling {cover_after:.2f}, "
                      f"before the switch {cover_before:.2f}; mean nearer the new α after "
                      f"{f_lag} windows (forget) vs {e_lag} (exact)")
        assert settle <= 20, report[-1]
        assert cover_after >= 0.8, report[-1]
        assert cover_before >= 0.8, report[-1]
        assert (np.abs(e_after - old) < np.abs(e_after - new)).all(), report[-1]
        assert abs(f_after - new) < abs(f_after - old), report[-1]
        assert e_lag >= 2 * f_lag + 5, report[-1]
    with capsys.disabled():
        print("\n" + "\n".join(report))


def test_forget_hmc_matches_grid(switching):
    w, _ = switching
    sel = np.r_[np.arange(0, 40), np.arange(K, K + 40)]
    g = track_windows(w[sel], update="forget", progress=False).table
    h = track_windows(w[sel], update="forget", sampler=HMC(num_warmup=100, num_samples=100),
                      progress=False).table
    z = (h["mean"] - g["mean"]) / h["mcse_mean"]
    assert np.sqrt(np.mean(z**2)) < 2.0
    assert (h["divergences"] == 0).all()
    assert {"r_hat", "ess_bulk", "divergences", "update", "sampler"} <= set(h.columns)


def test_inflate_and_temper_modes_differ_but_both_follow(switching):
    w, truth = switching
    sel = np.arange(0, K)
    t = track_windows(w[sel], update=Forget(mode="inflate"), progress=False).table
    assert (t["prior_scale"].iloc[1:] > 0).all()
    last = t["mean"].to_numpy()[-5:]
    assert np.all(np.abs(last - NEW) < np.abs(last - OLD))
    # λ = 1: forget/temper is exact
    a = track_windows(w[sel[:8]], update=Forget(lam=1.0), progress=False).table
    b = track_windows(w[sel[:8]], update="exact", progress=False).table
    np.testing.assert_allclose(a["mean"], b["mean"], atol=1e-12)


@pytest.mark.parametrize("update", ["forget", "moment"])
def test_track_result_posterior_per_row(switching, update):
    """One typed result: the table and the posterior of every row, aligned (both the batched
    and the recursive rules)."""
    w, _ = switching
    sel = np.r_[np.arange(0, 4), np.arange(K, K + 3)]
    res = track_windows(w[sel], update=update, sampler=Grid(num_samples=20, num_chains=2), progress=False)
    assert isinstance(res, TrackResult)
    tab = res.table
    assert len(tab) == 7 and list(tab.vehicle_id) == [1, 1, 1, 1, 2, 2, 2]
    assert res.idata.posterior["alpha"].shape == (2, 20, 7)
    np.testing.assert_allclose(res.posterior.mean, tab["mean"].to_numpy(), atol=1e-12)
    np.testing.assert_array_equal(res.posterior.meta["end_frame"].to_numpy(), tab["end_frame"].to_numpy())
    assert len(res.step(0)) == 2 and len(res.step(3)) == 1


# --------------------------------------------------------------- (d) bad input + tracks
@pytest.fixture(scope="module")
def tracks():
    from _tracks import make_tracks

    return make_tracks(duration=6.0)


def test_track_on_tracks_table(tracks):
    tab = track(tracks, [1, 2], progress=False).table
    assert set(tab.vehicle_id) == {1, 2}
    assert list(dict.fromkeys(tab.vehicle_id)) == [1, 2]
    per = tab.groupby("vehicle_id").size()
    assert (per == 30 - 14).all()  # 6 s at 5 Hz = 30 frames, stride 1
    assert (np.diff(tab[tab.vehicle_id == 1]["end_frame"]) > 0).all()
    for c in ("vehicle_id", "end_frame", "t_end", "mean", "sd", "hdi_low", "hdi_high", "mean_deg",
              "hdi_low_deg", "hdi_high_deg", "r_hat", "ess_bulk", "divergences", "update", "sampler"):
        assert c in tab.columns
    assert (tab.hdi_low <= tab["mean"]).all() and (tab["mean"] <= tab.hdi_high).all()


@pytest.mark.parametrize("kw, match", [
    (dict(update="bayes"), "update must be one of"),
    (dict(update="forget", forget=0.0), r"Forget: lam \(λ\) must lie in \(0, 1\]"),
    (dict(update="forget", forget=1.5), r"Forget: lam \(λ\) must lie in \(0, 1\]"),
    (dict(update="forget", forget_mode="shrink"), "Forget: mode must be one of"),
    (dict(forget=0.9), r"forget= applies to Forget, not to update=HMM\(\)"),
    (dict(overlap="count"), r"overlap= applies to Exact / Moment / Forget, not to update=HMM"),
    (dict(update="exact", rho=0.1), r"rho= applies to HMM, not to update=Exact"),
    (dict(sampler="nuts"), r"update=HMM\(\) is exact on its own α grid and takes no sampler"),
    (dict(update="exact", sampler="vi"), "sampler must be"),
    (dict(length=1), "length must be"),
])
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_bad_arguments(tracks, kw, match):
    with pytest.raises(ValueError, match=match):
        track(tracks, [1], progress=False, **kw)


def test_rule_objects_check_their_options():
    with pytest.raises(ValueError, match=r"HMM: rho must lie in \[0, 1\]"):
        HMM(rho=1.5)
    with pytest.raises(ValueError, match="needs rho=None too"):
        HMM(rho=0.1, tau=None)
    with pytest.raises(ValueError, match="Exact: overlap must be one of"):
        Exact(overlap="half")
    assert Forget(lam=0.8).to_dict() == {"update": "forget", "lam": 0.8, "mode": "temper", "overlap": "share"}


def test_legacy_flat_keywords_warn_and_map_to_the_rule():
    from svo_infer.temporal.updates import as_update
    with pytest.warns(DeprecationWarning, match=r"pass update=Forget\(lam=0.8\)"):
        rule = as_update("forget", {"forget": 0.8})
    assert rule == Forget(lam=0.8)
    with pytest.warns(DeprecationWarning):
        assert as_update(None, {"rho": 0.05, "grid_size": 96}) == HMM(rho=0.05, grid_size=96)


def test_unknown_vehicle(tracks):
    with pytest.raises(DataError, match="unknown vehicle id 77"):
        track(tracks, [1, 77], progress=False)


# --------------------------------------------------------------- (e) overlapping windows
def test_overlap_weights_count_each_action_once(tracks):
    from svo_infer import resample, windows
    from svo_infer.temporal.sequential import overlap_weights

    tracks = resample(tracks, hz=5)
    w1 = windows(tracks, vehicle_id=[1, 2], stride=1)
    wt = overlap_weights(w1).numpy()
    for v in (1, 2):
        sel = np.flatnonzero(w1.vehicle_id == v)
        assert wt[sel[0]] == 1.0 and np.allclose(wt[sel[1:]], 1 / 14)
        # every action counted once: total weight × 14 = the number of distinct actions
        assert wt[sel].sum() * 14 == pytest.approx(14 + len(sel) - 1)
    w14 = windows(tracks, vehicle_id=[1], stride=14)
    assert np.allclose(overlap_weights(w14).numpy(), 1.0)
    assert overlap_weights(w1, overlap="count") is None
    # share = count of the weighted likelihoods: the exact posterior of window k is the prior
    # times Π_j L_j^{w_j}
    sel = np.flatnonzero(w1.vehicle_id == 1)[:6]
    spec = WINDOW_MODEL.replace(degree=32)  # interpolation error ≈ 1e-11 nats: the test is of the weights' algebra
    share = track_windows(w1[sel], update="exact", likelihood=spec, progress=False).table
    assert np.allclose(share["loglik_weight"], wt[sel])
    like = spec.build(w1[sel], low=-math.pi / 2, high=math.pi)
    prior = default_prior()
    p = TruncatedNormal(*(getattr(prior, c).reshape(1) for c in ("loc", "scale", "low", "high")))

    def weighted(a, with_grad=False):
        return (like.log_prob(a.reshape(-1)[:, None].expand(-1, 6)) * torch.as_tensor(wt[sel])).sum(-1).reshape(a.shape)

    _, _, mean, sd = grid_posterior(weighted, p, 512)
    assert share["mean"].iloc[-1] == pytest.approx(float(mean[0]), abs=1e-8)
    assert share["sd"].iloc[-1] == pytest.approx(float(sd[0]), abs=1e-8)
    with pytest.raises(ValueError, match="overlap must be one of"):
        track(tracks, [1], update=Exact(overlap="half"), progress=False)


# --------------------------------------------------------------- (f) the simulator's merge
MERGE_SWITCH = {1: 6.0, 2: 4.0}  # target 3π/4 → π/8 at 6 s; ego 0 → π/4 at 4 s


def _merge_runs(seeds, **kw):
    from svo_infer.data import resample
    from svo_infer.sim import merge, merge_reward

    out = []
    for seed in seeds:
        tr, truth = merge(seed=seed)
        # the merge's drivers are window-level MaxEnt drivers (commit=14, β = 1): their own likelihood
        spec = WINDOW_MODEL.replace(reward=merge_reward(), actions="longitudinal")
        tab = track(resample(tr, hz=5), [2, 1], likelihood=spec, progress=False, **kw).table
        tt = truth.assign(t=truth["t"].round(3))[["vehicle_id", "t", "alpha"]]
        out.append(tab.assign(t=tab["t_end"].round(3)).merge(tt, on=["vehicle_id", "t"]))
    return out


def _settled_coverage(g, switch):
    """(settling windows after the switch, coverage after settling, coverage before); a run that
    never settles (the band never holds the truth for 5 windows running) has no "after settling":
    its coverage over every window after the switch is given instead."""
    inside = ((g.hdi_low <= g.alpha) & (g.alpha <= g.hdi_high)).to_numpy()
    before = g.t.to_numpy() <= switch
    nb = int(before.sum())
    s = _settling(inside, nb)
    after = inside[nb + s:] if nb + s < len(inside) else inside[nb:]
    return s, after.mean(), inside[before].mean()


def _target_lag(table, new=math.pi / 8, old=3 * math.pi / 4, switch=6.0):
    """Windows after the target's switch until its mean is nearer the new α for good."""
    m = table[(table.vehicle_id == 1) & (table.t > switch)]["mean"].to_numpy()
    nearer = np.abs(m - new) < np.abs(m - old)
    return next((i for i in range(len(m)) if nearer[i:].all()), len(m))


@pytest.mark.slow
def test_merge_forget_follows_switch_exact_lags_count_overconfident(capsys):
    """The simulator's merge (seeds 0–2): forget (λ = 0.9, overlap "share") settles within
    5 s of each switch, after which the 90 % band holds the truth in ≥ 80 % of windows;
    exact lags; counting overlapping windows in full (the paper) is overconfident."""
    seeds = (0, 1, 2)
    forget = _merge_runs(seeds, update="forget")
    exact = _merge_runs(seeds, update="exact")
    count = _merge_runs(seeds, update=Forget(overlap="count"))
    report = []
    for f, e, c, seed in zip(forget, exact, count, seeds, strict=True):
        for v, sw in MERGE_SWITCH.items():
            fv, cv = (x[x.vehicle_id == v] for x in (f, c))
            s, cov, cov_before = _settled_coverage(fv, sw)
            _, cov_count, _ = _settled_coverage(cv, sw)
            report.append(f"seed {seed} vehicle {v}: settling {s} windows ({0.2 * s:.1f} s), coverage "
                          f"after {cov:.2f} (before the switch {cov_before:.2f}); overlap=count "
                          f"coverage {cov_count:.2f}")
            assert s * 0.2 <= 5.0, report[-1]
            assert cov >= 0.8, report[-1]
        # the target (the clearer switch): forget's mean is nearer the new α within 5 s of the
        # switch; exact's much later (it never discounts the pre-switch windows)
        f_lag, e_lag = _target_lag(f), _target_lag(e)
        report.append(f"seed {seed} target: mean nearer the new α after {f_lag} windows (forget) vs "
                      f"{e_lag} (exact)")
        assert f_lag * 0.2 <= 5.0, report[-1]
        assert e_lag >= f_lag + 5, report[-1]
    cov_count = np.mean([_settled_coverage(c[c.vehicle_id == v], sw)[1] for c in count
                         for v, sw in MERGE_SWITCH.items()])
    report.append(f"overlap=count: mean coverage after settling {cov_count:.2f}")
    assert cov_count < 0.7, "\n".join(report)
    with capsys.disabled():
        print("\n" + "\n".join(report))


@pytest.mark.statistical
def test_track_nuts_agrees_with_grid_on_the_merge():
    """sampler="nuts" in track starts Pyro's chains at the quadrature mean: the target's first
    windows (whose log posterior also has a −15-nat local maximum at the lower bound, where a
    chain started by Pyro's default got stuck: R-hat 1.83) agree with the exact posterior."""
    from svo_infer.data import resample
    from svo_infer.sim import merge, merge_reward

    tr, _ = merge(seed=0, duration=3.6)
    tr = resample(tr, hz=5)
    kw = dict(likelihood=WINDOW_MODEL.replace(reward=merge_reward(), actions="longitudinal"), progress=False,
              update="forget")
    g = track(tr, [1], sampler="grid", **kw).table
    # 2 × 400 draws: with 2 × 100 the ESS is ≈ 50 per window and the MCSE itself too noisy for a 4σ test
    n = track(tr, [1], sampler=NUTS(num_warmup=100, num_samples=400, num_chains=2), **kw).table
    assert len(n) == len(g) == 5
    z = (n["mean"] - g["mean"]).abs() / n["mcse_mean"]
    assert (z < 4).all(), z
    assert (n["r_hat"] < 1.1).all()
