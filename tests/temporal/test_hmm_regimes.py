"""Regimes (``HMM(tastes="regime")``): α and the driver's tastes constant between switches.

Against truth: the change-point recursions against brute-force enumeration of every
segmentation of a short track; without taste statistics they equal the stay/switch
forward–backward; the segment's closed-form ν integral against quadrature; on a simulated merge
without a switch the chain at ρ → 0 reads what the pooled ``exact`` rule reads.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

import svo_infer as svo
from svo_infer.temporal.hmm import HMMKernel, alpha_grid, forward_backward
from svo_infer.temporal.hmm.regimes import (
    regime_posterior,
    segment_evidence,
    segment_marginals,
    segment_terms,
)

F64 = torch.float64
LOG2PI = math.log(2 * math.pi)


def _random_track(T=5, G=6, m=2, seed=0, with_stats=True):
    gen = torch.Generator().manual_seed(seed)
    Q = -torch.rand(T, G, generator=gen, dtype=F64) * 2
    L = torch.randn(T, G, generator=gen, dtype=F64) * 0.3
    if not with_stats:
        stats = torch.zeros(T, G, m * (m + 1) // 2 + m, dtype=F64)
    else:
        J = torch.randn(T, G, m, generator=gen, dtype=F64) * 0.5  # a = JJᵀ (rank 1), b = J r
        r = torch.randn(T, G, generator=gen, dtype=F64)
        a = J[..., :, None] * J[..., None, :]
        iu = torch.triu_indices(m, m)
        stats = torch.cat([a[..., iu[0], iu[1]], J * r[..., None]], -1)
    dof = torch.ones(T, dtype=F64)
    return Q, L, stats, dof


def _segment_logev(Q, L, stats, dof, var, log_pi, beta, s, e):
    """Brute force: one segment's log evidence, ν integrated by a 2-D Gauss–Hermite rule."""
    x, w = np.polynomial.hermite_e.hermegauss(60)
    w = w / math.sqrt(2 * math.pi)
    sd = torch.sqrt(var / beta)
    nu = torch.stack(torch.meshgrid(torch.as_tensor(x) * sd[0], torch.as_tensor(x) * sd[1], indexing="ij"), -1)
    wt = torch.as_tensor(np.outer(w, w))
    tot = 0.0
    lse = []
    for g in range(Q.shape[1]):
        acc = torch.zeros_like(wt)
        for t in range(s, e + 1):
            p, r_, q, b0, b1 = stats[t, g]
            a = torch.tensor([[p, r_], [r_, q]], dtype=F64)
            b = torch.stack([b0, b1])
            quad = torch.einsum("...i,ij,...j->...", nu, a, nu)
            acc = acc + beta * (Q[t, g] + (nu * b).sum(-1) - 0.5 * quad) + 0.5 * dof[t] * math.log(beta) \
                + 0.5 * L[t, g] - 0.5 * dof[t] * LOG2PI
        lse.append(log_pi[g] + torch.log((wt * torch.exp(acc)).sum()))
    tot = torch.logsumexp(torch.stack(lse), 0)
    return float(tot)


def test_segment_evidence_is_the_nu_integral():
    Q, L, stats, dof = _random_track()
    var = torch.tensor([1.5**2, 0.5**2], dtype=F64)
    log_pi = torch.log(torch.full((Q.shape[1],), 1 / Q.shape[1], dtype=F64))
    Qp, Lp, D = segment_terms(Q, L, stats, dof, var)
    beta = torch.tensor([0.7, 2.0], dtype=F64)
    m = segment_evidence(Qp, Lp, D, log_pi, beta)
    for k, bt in enumerate(beta):
        for s, e in [(0, 0), (1, 3), (0, 4)]:
            ref = _segment_logev(Q, L, stats, dof, var, log_pi, float(bt), s, e)
            assert abs(float(m[k, s, e]) - ref) < 1e-8, (k, s, e)
    assert torch.isinf(m[:, 3, 1]).all()  # e < s: no segment


def _enumerate(m, rho, gaps, post):
    """Every segmentation of T steps: log evidence and smoothed masses (T, G) by brute force."""
    T = m.shape[0]
    total, acc = [], []
    for cuts in itertools.product([0, 1], repeat=T - 1):
        starts = [0] + [i + 1 for i, c in enumerate(cuts) if c]
        ends = [s - 1 for s in starts[1:]] + [T - 1]
        lp = 0.0
        for i in range(1, T):
            rho_n = 1 - (1 - rho) ** int(gaps[i])
            lp += math.log(rho_n) if i in starts else math.log1p(-rho_n)
        lp += sum(float(m[s, e]) for s, e in zip(starts, ends, strict=True))
        marg = torch.zeros(T, post.shape[-1], dtype=F64)
        for s, e in zip(starts, ends, strict=True):
            marg[s : e + 1] = post[s, e]
        total.append(lp)
        acc.append(marg)
    lw = torch.tensor(total, dtype=F64)
    w = torch.softmax(lw, 0)
    return float(torch.logsumexp(lw, 0)), (w[:, None, None] * torch.stack(acc)).sum(0)


@pytest.mark.parametrize("rho", [0.05, 0.4])
def test_recursions_equal_enumeration_of_every_segmentation(rho):
    T, G = 6, 5
    Q, L, stats, dof = _random_track(T, G, seed=3)
    var = torch.tensor([2.0**2, 0.4**2], dtype=F64)
    log_pi = torch.log_softmax(torch.randn(G, generator=torch.Generator().manual_seed(1), dtype=F64), 0)
    gaps = torch.tensor([1, 1, 2, 1, 3, 1])
    Qp, Lp, D = segment_terms(Q, L, stats, dof, var)
    beta = torch.tensor([1.3], dtype=F64)
    m = segment_evidence(Qp, Lp, D, log_pi, beta)
    r = regime_posterior(m, rho, gaps)
    post = torch.nan_to_num(torch.softmax(log_pi + beta[0] * Qp + 0.5 * Lp, -1), nan=0.0)
    ll, smooth_ref = _enumerate(m[0], rho, gaps, post)
    assert abs(float(r["loglik"][0]) - ll) < 1e-10
    sm, fl = segment_marginals(Qp, Lp, log_pi, beta, r["segments"], r["ending"])
    assert torch.allclose(sm[0], smooth_ref, atol=1e-12)
    # filtered at t: the enumeration of the first t + 1 steps
    for t in range(T):
        mt = segment_evidence(Qp[: t + 1, : t + 1], Lp[: t + 1, : t + 1], D[: t + 1, : t + 1], log_pi, beta)
        llt, sm_t = _enumerate(mt[0], rho, gaps[: t + 1], post[: t + 1, : t + 1])
        assert torch.allclose(fl[0, t], sm_t[t], atol=1e-12), t
        assert abs(float(r["log_norm"][0, : t + 1].sum()) - llt) < 1e-10


def test_without_taste_statistics_regimes_equal_the_stay_switch_chain():
    T, G = 12, 9
    Q, L, stats, dof = _random_track(T, G, seed=5, with_stats=False)
    var = torch.tensor([3.0**2, 0.5**2], dtype=F64)
    grid = alpha_grid(None, G, -1.0, 1.0)
    gaps = torch.ones(T, dtype=torch.long)
    gaps[4] = 3
    Qp, Lp, D = segment_terms(Q, L, stats, dof, var)
    beta = torch.tensor([0.8], dtype=F64)
    for rho in (1e-3, 0.1, 0.7):
        r = regime_posterior(segment_evidence(Qp, Lp, D, grid.log_prior, beta), rho, gaps)
        sm, fl = segment_marginals(Qp, Lp, grid.log_prior, beta, r["segments"], r["ending"])
        le = (0.8 * Q + 0.5 * dof[:, None] * math.log(0.8) + 0.5 * L - 0.5 * dof[:, None] * LOG2PI)[None]
        ref = forward_backward(le, HMMKernel(grid, rho), gaps=gaps[None])
        assert abs(float(r["loglik"][0] - ref.loglik[0])) < 1e-10
        assert torch.allclose(r["log_norm"][0], ref.log_norm[0], atol=1e-10)
        assert torch.allclose(sm[0], ref.smoothed[0], atol=1e-12)
        assert torch.allclose(fl[0], ref.filtered[0], atol=1e-12)


def test_options_are_checked():
    with pytest.raises(ValueError, match="tastes"):
        svo.HMM(tastes="track")
    with pytest.raises(ValueError, match="tau=0"):
        svo.HMM(tau=0.05, tastes="regime")
    with pytest.raises(ValueError, match="tau=0"):
        svo.HMM(tau=None, tastes="regime")
    assert svo.HMM().tastes_rule == "regime"  # the default with tau = 0
    assert svo.HMM(tau=0.05).tastes_rule == "step" and svo.HMM(tau=None).tastes_rule == "step"


# ---------------------------------------------------------------------------- on simulated merges
def _merge_spec():
    reward = svo.RewardModel.load(svo.sample_data_path("merge/reward.json"))
    return svo.LikelihoodSpec(reward=reward, actions="longitudinal", scoring="first-action")


def _in_set(table, truth):
    from svo_infer.temporal.hmm import parse_hdi_set

    return np.array([any(lo <= a <= hi for lo, hi in parse_hdi_set(s)) for s, a in zip(table["hdi_set"], truth,
                                                                                         strict=True)])


@pytest.fixture(scope="module")
def receding_merge():
    from svo_infer.data import resample
    from svo_infer.sim import merge

    tr, tru = merge(seed=1, commit=1, safety_params=None)
    return resample(tr, hz=5), tru[tru["vehicle_id"] == 1]


def test_default_regimes_find_the_switch_and_cover_both_phases(receding_merge):
    """Receding-horizon drivers (commit = 1, safety layer): the target yields (3π/4) until 6 s,
    then π/8. With one taste offset per regime (the default) the smoothed P(α > π/2) falls at the
    switch and the 90 % HDI set holds the truth on every step; each step's tastes integrated
    separately read the yielding phase narrowly below the truth (its band misses 3π/4 with
    sd < 0.1: confidently wrong)."""
    tracks, g = receding_merge
    res = svo.track(tracks, [1], likelihood=_merge_spec(), progress=False)
    assert res.table.attrs["tastes"] == "regime"
    t, m = res.table, res.marginals
    truth = np.interp(t["t_action"], g["t"], g["alpha"])
    p_high = (m["smoothed"] * m["weights"] * (m["grid"] > math.pi / 2)).sum(-1)
    ta = t["t_action"].to_numpy()
    assert (p_high[ta < 5.5] > 0.5).all() and (p_high[ta > 7.0] < 0.05).all(), p_high
    assert _in_set(t, truth).all()
    step = svo.track(tracks, [1], likelihood=_merge_spec(), update=svo.HMM(tastes="step"), progress=False).table
    yielding = ta < 5.5
    assert not _in_set(step, truth)[yielding].any() and (step["sd"][yielding] < 0.1).all()


def test_default_regimes_are_not_confident_where_a_slower_driver_explains_the_yield():
    """The bundled merge (plans executed for 14 steps): a yield and a lower desired speed both
    slow the target down; with one offset per regime the yielding phase is not read as a yield
    (the band sits around 0, sd > 0.3 on every step: the data do not tell the two apart), where
    per-step offsets read 2.05 ± 0.04 against a truth of 2.36."""
    tracks = svo.resample(svo.read_tracks(svo.sample_data_path("merge/ngsim_merge.txt")), hz=5)
    res = svo.track(tracks, [1], likelihood=_merge_spec(), progress=False)
    t = res.table
    early = t["t_action"].to_numpy() < 5.5
    assert (t["sd"][early] > 0.3).all()
    step = svo.track(tracks, [1], likelihood=_merge_spec(), update=svo.HMM(tastes="step"), progress=False).table
    assert (step["sd"][early] < 0.1).all() and (step["hdi_high"][early] < 3 * math.pi / 4).all()


def test_without_switches_regimes_read_what_the_pooled_exact_rule_reads():
    """ρ → 0: one regime for the whole track, so the chain's α marginal is the pooled posterior
    with one taste offset for the driver — what ``update="exact"`` reads at the track's last
    window (different code: composite interpolants, the grid sampler)."""
    from svo_infer.data import resample
    from svo_infer.sim import MERGE_TARGET, merge, merge_reward

    tr, _ = merge(seed=11, target_alpha=((0.0, 3 * math.pi / 4),))
    tracks = resample(tr, hz=5)
    spec = svo.LikelihoodSpec(reward=merge_reward(), actions="longitudinal", scoring="first-action")
    hmm = svo.track(tracks, [MERGE_TARGET], likelihood=spec, update=svo.HMM(rho=1e-12), progress=False).table
    ex = svo.track(tracks, [MERGE_TARGET], likelihood=spec, update="exact", progress=False).table
    last = ex.iloc[-1]
    print(f"regime HMM {hmm['mean'].iloc[0]:.3f} ± {hmm['sd'].iloc[0]:.3f}; exact {last['mean']:.3f} ± {last['sd']:.3f}")
    assert np.allclose(hmm["mean"], hmm["mean"].iloc[0], atol=1e-9)  # one regime: every step alike
    assert abs(hmm["mean"].iloc[0] - last["mean"]) < 0.03 and abs(hmm["sd"].iloc[0] - last["sd"]) < 0.03
    # the driver's offsets beside α: the exact rule's (from its draws) and the chain's (closed form)
    for name in ("desired_speed", "progress"):
        print(f"{name}: regime {hmm[name + '_mean'].iloc[0]:.3f} ± {hmm[name + '_sd'].iloc[0]:.3f}; "
              f"exact {last[name + '_mean']:.3f} ± {last[name + '_sd']:.3f}")
        assert abs(hmm[name + "_mean"].iloc[0] - last[name + "_mean"]) < 0.1 * last[name + "_sd"] + 1e-3
        assert abs(hmm[name + "_sd"].iloc[0] / last[name + "_sd"] - 1) < 0.1


def test_segment_tastes_equal_enumeration():
    """The offsets' smoothed mean and sd at each step = brute force over every segmentation, α
    grid point and β node (ν | segment, α, β ~ N(V b, V/β))."""
    from svo_infer.model.likelihood.nuisance import _conditional
    from svo_infer.temporal.hmm.regimes import segment_tastes

    T, G = 5, 4
    Q, L, stats, dof = _random_track(T, G, seed=9)
    var = torch.tensor([2.0**2, 0.5**2], dtype=F64)
    log_pi = torch.log(torch.full((G,), 1 / G, dtype=F64))
    gaps = torch.ones(T, dtype=torch.long)
    Qp, Lp, D = segment_terms(Q, L, stats, dof, var)
    beta = torch.tensor([0.6, 1.7], dtype=F64)
    lw_beta = torch.tensor([0.3, -0.2], dtype=F64)  # arbitrary prior weights of the two nodes
    m = segment_evidence(Qp, Lp, D, log_pi, beta)
    r = regime_posterior(m, 0.2, gaps)
    wk = torch.softmax(lw_beta + r["loglik"], 0)
    mean, sd = segment_tastes(stats, Qp, Lp, log_pi, beta, wk[:, None, None] * r["segments"], var)
    # brute force
    c = torch.cat([torch.zeros(1, G, stats.shape[-1], dtype=F64), torch.cumsum(stats, 0)], 0)
    m1 = torch.zeros(T, 2, dtype=F64)
    m2 = torch.zeros(T, 2, dtype=F64)
    tot = 0.0
    for k in range(2):
        for cuts in itertools.product([0, 1], repeat=T - 1):
            starts = [0] + [i + 1 for i, cc in enumerate(cuts) if cc]
            ends = [s - 1 for s in starts[1:]] + [T - 1]
            lp = float(lw_beta[k]) + sum(math.log(0.2) if i in starts else math.log(0.8) for i in range(1, T))
            lp += sum(float(m[k, s, e]) for s, e in zip(starts, ends, strict=True))
            w = math.exp(lp)
            tot += w
            for s, e in zip(starts, ends, strict=True):
                _, V, Vb, _ = _conditional(c[e + 1] - c[s], var)  # (G, 2[, 2])
                pa = torch.softmax(log_pi + beta[k] * Qp[s, e] + 0.5 * Lp[s, e], -1)  # (G,)
                mu = (pa[:, None] * Vb).sum(0)
                ex2 = (pa[:, None] * (Vb**2 + torch.diagonal(V, dim1=-2, dim2=-1) / beta[k])).sum(0)
                m1[s : e + 1] += w * mu
                m2[s : e + 1] += w * ex2
    ref_mean = m1 / tot
    ref_sd = (m2 / tot - ref_mean**2).sqrt()
    assert torch.allclose(mean, ref_mean, atol=1e-10) and torch.allclose(sd, ref_sd, atol=1e-10)
