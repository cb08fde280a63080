"""The diffusion predictor on simulator clips (svo_infer.sim): SVO-dependent futures.

CI-sized: 160 merge scenes (one clip each, ~5–10 s to simulate on one core, cached as an .npz
under the temp dir afterwards), a small U-Net (16-32-32-64, T = 50) trained 300 iterations,
DDIM-20 sampling with K = 10.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from diffusion import (
    DiffusionConfig,
    TrainConfig,
    constant_velocity,
    min_ade,
    predict,
    train,
)
from diffusion.simdata import SIM_ALPHAS, simulated_clips
from svo_infer.data import split

torch.set_num_threads(1)

N_SCENES = 160
CFG = dict(channels=(16, 32, 32, 64), hidden_dim=32, steps=50)
K, SAMPLE_STEPS = 10, 20


@pytest.fixture(scope="module")
def sim():
    data = simulated_clips(N_SCENES, seed=0)
    tr_c, _, te_c = split(data.clips, (0.7, 0.0, 0.3), seed=0)
    return data, data[data.index_of(tr_c)], data[data.index_of(te_c)]


def test_simulated_clips_layout_and_truth(sim):
    data, tr, te = sim
    n = len(data)
    assert n >= 0.9 * N_SCENES  # one clip per scene, a few lost when the ego is not the merger
    c = data.clips
    assert c.target_history.shape == (n, 15, 6) and c.target_future.shape == (n, 25, 2)
    assert c.dt == 0.2 and np.allclose(c.t0, 2.8)
    assert np.all(c.ego_id == c.target_id + 1)  # the ego is the merger
    assert set(np.round(data.alpha, 6)) == set(np.round(SIM_ALPHAS, 6))
    assert data.draws.shape[0] == n and data.draws.shape[1] >= 50
    assert np.isfinite(data.draws).all() and np.isfinite(data.post_sd).all()
    # the split is grouped by vehicle and covers everything once
    assert len(tr) + len(te) == n
    assert not set(tr.clips.target_id) & set(te.clips.target_id)
    # futures depend on alpha: prosocial targets fall behind constant velocity when merged on
    dx = (c.target_future[:, -1, 0] - constant_velocity(c)[:, -1, 0]).numpy()
    lo = dx[(data.alpha == 0.0) & data.merges].mean()
    hi = dx[(data.alpha >= math.pi / 2 - 1e-9) & data.merges].mean()
    assert hi < lo - 2.0, (lo, hi)


def test_cache_round_trip(tmp_path):
    a = simulated_clips(6, seed=5, cache_dir=tmp_path)
    b = simulated_clips(6, seed=5, cache_dir=tmp_path)
    assert not a.info["cached"] and b.info["cached"]
    assert torch.equal(a.clips.target_future, b.clips.target_future)
    assert torch.equal(a.clips.neighbour_mask, b.clips.neighbour_mask)
    assert list(a.clips.recording) == list(b.clips.recording)
    np.testing.assert_array_equal(a.draws, b.draws)
    np.testing.assert_array_equal(a.alpha, b.alpha)


def test_sim_trained_model_beats_cv_and_vanilla(sim):
    """True-α conditioning beats constant velocity and the vanilla DDPM on held-out vehicles;
    training on the posterior draws runs end to end."""
    _, tr, te = sim
    tc = TrainConfig(iterations=300, lr=2e-3, curriculum=(25, 50), progress=False, seed=0)
    true_a = train(tr.clips, tr.alpha, DiffusionConfig(**CFG), tc).predictor
    vanilla = train(
        tr.clips, None, DiffusionConfig(**CFG, use_svo=False, use_plan=False), tc
    ).predictor
    # posterior α: a fresh draw from each clip's (N, S) posterior draws every time it is used
    tc_post = TrainConfig(iterations=150, lr=2e-3, curriculum=(25, 50), progress=False, seed=0)
    post_res = train(tr.clips, tr.draws, DiffusionConfig(**CFG), tc_post)
    assert all(math.isfinite(v) for v in post_res.losses)
    assert np.mean(post_res.losses[-30:]) < np.mean(post_res.losses[:30])

    gt = te.clips.target_future
    kw = dict(k=K, steps=SAMPLE_STEPS, seed=0)
    cv = min_ade(constant_velocity(te.clips), gt)
    m_true = min_ade(predict(true_a, te.clips, te.alpha, **kw).trajectories, gt)
    m_van = min_ade(predict(vanilla, te.clips, None, **kw).trajectories, gt)
    p_post = predict(post_res.predictor, te.clips, te.draws, **kw)
    m_post = min_ade(p_post.trajectories, gt)
    # the alphas used at prediction come from each clip's own posterior draws
    assert all(float(a) in set(te.draws[0].tolist()) for a in p_post.alpha[0])
    print(
        f"\nminADE_{K} on {len(te)} held-out simulator clips (DDIM-{SAMPLE_STEPS}): "
        f"CV {cv:.3f}  vanilla {m_van:.3f}  true-alpha {m_true:.3f}  "
        f"posterior-alpha (150 it) {m_post:.3f}"
    )
    assert math.isfinite(m_post)
    # measured (seed 0): CV 1.15, vanilla 0.85, true-α 0.48
    assert m_true < 0.8 * cv
    assert m_true < 0.85 * m_van
