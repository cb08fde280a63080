"""The prior on the HMM's switch probability ρ (svo_infer.temporal.hmm.prior): its Beta law against
scipy, ρ integrated out against a dense quadrature, a track without a switch, and the
maximum-likelihood option against the numbers of the release before the prior."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import logsumexp
from scipy.stats import beta as beta_law

import svo_infer as svo
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.temporal.hmm import (
    HMMKernel,
    SwitchPrior,
    alpha_grid,
    forward_backward,
    integrate_rho,
    sample_paths,
)
from svo_infer.temporal.updates import HMM

F64 = torch.float64


@pytest.mark.parametrize("dt", [0.1, 0.2, 1.0])
def test_switch_prior_is_the_beta_law_with_those_quantiles(dt):
    p = SwitchPrior(every=(10.0, 60.0), mass=0.9)
    lo, hi = p.interval(dt)
    assert lo == pytest.approx(1 - math.exp(-dt / 60), rel=1e-12)
    assert hi == pytest.approx(1 - math.exp(-dt / 10), rel=1e-12)
    a, b = p.beta(dt)
    assert beta_law.cdf(lo, a, b) == pytest.approx(0.05, abs=1e-8)
    assert beta_law.cdf(hi, a, b) == pytest.approx(0.95, abs=1e-8)
    assert a > 1  # zero density at ρ = 0
    r = np.array([1e-3, 1e-2, 0.1])
    assert np.allclose(p.log_density(r, dt), beta_law.logpdf(r, a, b), rtol=1e-12)
    q = SwitchPrior(every=(2.0, 5.0), mass=0.5)
    a2, b2 = q.beta(dt)
    assert beta_law.cdf(q.interval(dt), a2, b2) == pytest.approx([0.25, 0.75], abs=1e-8)


def test_switch_prior_rejects_bad_input():
    with pytest.raises(ValueError, match="0 < T_lo < T_hi"):
        SwitchPrior(every=(60.0, 10.0))
    with pytest.raises(ValueError, match="0 < T_lo < T_hi"):
        SwitchPrior(every=(0.0, 10.0))
    with pytest.raises(ValueError, match=r"every must be \(T_lo, T_hi\)"):
        SwitchPrior(every=10.0)
    with pytest.raises(ValueError, match=r"mass must lie in \(0, 1\)"):
        SwitchPrior(mass=1.0)
    with pytest.raises(ValueError, match="dt must be > 0"):
        SwitchPrior().beta(0.0)
    with pytest.raises(ValueError, match="rho_prior must be a SwitchPrior"):
        HMM(rho_prior=(3.0, 300.0))
    assert HMM().rho_prior == SwitchPrior() and HMM(rho_prior=None).rho_prior is None
    assert HMM().to_dict()["rho_prior"] == {"every": (10.0, 60.0), "mass": 0.9}


def test_integrate_rho_equals_a_dense_quadrature():
    """3 tracks of Gaussian emissions on a 24-point grid: the ρ posterior, the smoothed mixture
    and the filtered mixture (the other tracks in full, this one up to t) against a 400-node
    trapezoid rule in logit ρ, the filtered one with each track's evidence up to t recomputed
    from its truncated track."""
    grid = alpha_grid(TruncatedNormal(0.3, 0.8, -math.pi / 2, math.pi), 24)
    gen = torch.Generator().manual_seed(5)
    path = sample_paths(HMMKernel(grid, 0.05), 3, 30, gen)
    sig = 0.5
    y = grid.points[path] + sig * torch.randn(3, 30, generator=gen, dtype=F64)
    le = -0.5 * ((y[..., None] - grid.points) / sig) ** 2
    prior = SwitchPrior(every=(2.0, 20.0))
    dt = 0.2

    def run(r, smooth, pit):
        p = forward_backward(le, HMMKernel(grid, r), smooth=smooth)
        out = {"filtered": p.filtered, "smoothed": p.smoothed, "loglik": p.loglik,
               "cum_loglik": p.log_norm.cumsum(-1)}
        if pit:
            out["pit"] = torch.zeros(3, 30, dtype=F64)
        return out

    res = integrate_rho(run, lambda r: prior.log_density(r, dt))
    # dense reference
    u = np.linspace(math.log(1e-6 / (1 - 1e-6)), 0.0, 400)
    rho = 1 / (1 + np.exp(-u))
    ll = np.stack([forward_backward(le, HMMKernel(grid, float(r)), smooth=False).loglik.numpy() for r in rho])
    lw = prior.log_density(rho, dt) + np.log(rho * (1 - rho)) + np.log(np.gradient(u))
    logp = lw + ll.sum(-1)
    w = np.exp(logp - logsumexp(logp))
    cdf = np.cumsum(w) - 0.5 * w  # mid-point CDF at each node
    med = float(np.interp(0.5, cdf, rho))
    assert res["rho"] == pytest.approx(med, rel=0.01)
    assert res["rho_mean"] == pytest.approx(float(w @ rho), rel=0.01)
    assert res["rho_low"] == pytest.approx(float(np.interp(0.05, cdf, rho)), rel=0.02)
    assert res["rho_high"] == pytest.approx(float(np.interp(0.95, cdf, rho)), rel=0.02)
    assert res["loglik_total"] == pytest.approx(float(logsumexp(logp)), abs=1e-3)
    assert np.allclose(res["loglik"].numpy(), logsumexp(lw[:, None] + ll, 0), atol=1e-3)
    keep = w > 1e-12
    sm = sum(wk * forward_backward(le, HMMKernel(grid, float(r))).smoothed for wk, r in zip(w[keep], rho[keep], strict=True))
    assert float((res["smoothed"] - sm).abs().max()) < 1e-5
    for b, t in ((0, 0), (1, 7), (2, 29)):
        cum = np.array([forward_backward(le[b : b + 1, : t + 1], HMMKernel(grid, float(r)), smooth=False)
                        .loglik.numpy()[0] for r in rho])
        lf = lw + ll.sum(-1) - ll[:, b] + cum
        wf = np.exp(lf - logsumexp(lf))
        ref = sum(wk * forward_backward(le[b : b + 1, : t + 1], HMMKernel(grid, float(r)), smooth=False)
                  .filtered[0, t] for wk, r in zip(wf[wf > 1e-12], rho[wf > 1e-12], strict=True))
        assert float((res["filtered"][b, t] - ref).abs().max()) < 1e-5, (b, t)
    assert not res["at_bound"]


def _no_switch_merge():
    from svo_infer.data import resample
    from svo_infer.sim import MERGE_TARGET, merge, merge_reward

    tr, _ = merge(seed=3, target_alpha=[(0.0, 3 * math.pi / 4)])
    spec = svo.LikelihoodSpec(reward=merge_reward(), actions="longitudinal", scoring="first-action")
    return resample(tr, hz=5), [MERGE_TARGET], spec


def test_prior_keeps_rho_away_from_zero_on_a_track_without_a_switch():
    """A merge whose target keeps α = 3π/4 (the simulator's merge defaults otherwise): maximum
    likelihood puts ρ at its lower bound 1e-6 (the release before the prior did the same); the
    default prior's posterior median stays inside the prior's 90 % range and its 90 % interval
    clear of 0, reported in the table and attrs."""
    tracks, ids, spec = _no_switch_merge()
    ml = svo.track(tracks, ids, likelihood=spec, update=HMM(grid_size=96, rho_prior=None), progress=False).table
    assert ml.attrs["rho"] == 1e-6 and ml.attrs["rho_at_bound"] and ml.attrs["rho_prior"] is None
    assert "rho_low" not in ml.columns
    t = svo.track(tracks, ids, likelihood=spec, update=HMM(grid_size=96), progress=False).table
    a = t.attrs
    lo, hi = SwitchPrior().interval(0.2)
    assert lo < a["rho"] < hi, a["rho"]
    assert 1e-3 < a["rho_low"] < a["rho"] < a["rho_high"] < 0.05, (a["rho_low"], a["rho_high"])
    assert (t["rho"] == a["rho"]).all() and (t["rho_low"] == a["rho_low"]).all()
    assert a["rho_prior"]["beta_a"] == pytest.approx(SwitchPrior().beta(0.2)[0])
    assert np.isclose(sum(a["rho_posterior"]["mass"]), 1.0) and not a["rho_at_bound"]
    assert a["rho_method"].startswith("integrated")
    # the α reading barely moves: the yielding target reads the same within 0.05 rad
    assert np.abs(t["mean"].to_numpy() - ml["mean"].to_numpy()).max() < 0.05


def test_maximum_likelihood_option_reproduces_the_release_before_the_prior():
    """HMM(rho_prior=None) is the maximum-likelihood ρ of the previous release: the numbers that
    release printed on the bundled merge (vehicles 2 and 1, grid 96) and on the no-switch merge
    (the pipeline agrees with itself to ~1e-14 from run to run). Re-pinned on 2026-12-22, when the
    windows' previous acceleration became the action before the window instead of the window's
    own first action (docs/model.md, "Windows and actions"): that release printed ρ = 0.09035,
    log L = 48.160, mean[5] = −0.3795, filt_mean[40] = 0.02933 and, on the no-switch merge,
    log L = 17.005, mean[10] = 2.0841; on the corrected windows ρ = 0.090647, log L = 48.391,
    mean[5] = −0.37558, hdi_high[30] = 0.95901, filt_mean[40] = 0.029376 and log L = 17.765,
    mean[10] = 2.08568. Re-pinned again the same day when ``resample`` stopped filtering tables that
    are already band limited (the bundled merge is smoothed over 2.1 s by its loader, the no-switch
    merge is the simulator's exact motion: docs/model.md, "Windows and actions"); the same rule on
    those windows gives the numbers below."""
    merge_tracks = svo.resample(svo.read_tracks(svo.sample_data_path("merge/ngsim_merge.txt")), hz=5)
    reward = svo.RewardModel.load(svo.sample_data_path("merge/reward.json"))
    # that release assumed the drivers' tastes (desired speed, progress weight): so does this check
    spec = svo.LikelihoodSpec(reward=reward, actions="longitudinal", scoring="first-action", nuisance=None)
    t = svo.track(merge_tracks, [2, 1], update=HMM(grid_size=96, rho_prior=None), likelihood=spec,
                  progress=False).table
    assert t.attrs["rho"] == pytest.approx(0.09107983639221348, rel=1e-9)
    assert t.attrs["loglik_total"] == pytest.approx(47.4275406075082, rel=1e-9)
    assert float(t["mean"].iloc[5]) == pytest.approx(-0.3736147513677188, rel=1e-9)
    assert float(t["hdi_high"].iloc[30]) == pytest.approx(1.0086165887840914, rel=1e-9)
    assert float(t["filt_mean"].iloc[40]) == pytest.approx(0.03019640093849779, rel=1e-7)
    tracks, ids, spec2 = _no_switch_merge()
    spec2 = spec2.replace(nuisance=None)
    t2 = svo.track(tracks, ids, likelihood=spec2, update=HMM(grid_size=96, rho_prior=None), progress=False).table
    assert t2.attrs["loglik_total"] == pytest.approx(0.5896799150776153, rel=1e-9)
    assert float(t2["mean"].iloc[10]) == pytest.approx(2.0832053479204684, rel=1e-9)
    # and the prior changes them: ρ's posterior median is not the ML ρ
    t3 = svo.track(merge_tracks, [2, 1], update=HMM(grid_size=96), likelihood=spec, progress=False).table
    assert t3.attrs["rho_low"] < t3.attrs["rho"] < t3.attrs["rho_high"]
    assert abs(t3.attrs["rho"] - t.attrs["rho"]) > 1e-3
