"""Laplace log Z(α) against importance sampling on windows built from recordings.

The response reward (``RewardModel.response()``), d = 28 (both axes, 14 steps), on windows of the
bundled HighD sample with the most neighbours present (8 neighbour slots), at α over the whole
support where the MaxEnt law exists ([−π/2, π] for these windows: no α is excluded). Importance
sampling: 30,000 draws from a multivariate t (6 degrees of freedom, scale 1.3²· the Laplace
covariance) at u*(α) (an independent Newton solution, ``tests/_windows._optimum_actions``).
Target: the optimum expansion within 0.1 nats of IS everywhere on the support; the demo
expansion's worst error is printed and documented (docs/model.md), not asserted small.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from _windows import is_log_z

import svo_infer as svo
from svo_infer.model.likelihood import LikelihoodSpec
from svo_infer.model.reward import RewardModel

SAMPLE = Path(svo.__file__).parent / "sample_data" / "highd" / "01_tracks.csv"


@pytest.mark.slow
def test_optimum_log_z_against_importance_sampling_on_highd_response_reward(runslow):
    """Full size (``--runslow``, ~40 s): 3 windows × 7 α, 30,000 draws; default: 1 window × 4 α."""
    rm = RewardModel.response()
    wins = svo.windows(svo.resample(svo.read_tracks(SAMPLE), hz=5), stride=5)
    busy = torch.argsort(wins.neighbour_mask.any(-1).sum(1), descending=True, stable=True)
    pick = [0, 40, 80] if runslow else [40]  # among the most crowded windows
    w = wins[busy[pick].numpy()]
    assert w.flat_actions().shape[1] >= 28
    alphas = np.linspace(-math.pi / 2, math.pi, 7 if runslow else 4)
    # log P of the whole plan with β = 1: log Z is what is compared
    opt = LikelihoodSpec(reward=rm, laplace="optimum", scoring="window", rationality=None, nuisance=None).build(w)
    demo = LikelihoodSpec(reward=rm, laplace="demo", scoring="window", rationality=None, nuisance=None).build(w)
    assert not opt.restricted.any() and not demo.restricted.any()  # the law exists on the whole support
    at = torch.as_tensor(alphas)[:, None].expand(-1, len(w))
    ll_opt, ll_demo = opt.log_prob(at).numpy(), demo.log_prob(at).numpy()
    u = w.flat_actions()
    err_o, err_d = [], []
    for n in range(len(w)):
        for j, a in enumerate(alphas):
            log_z, se, ess = is_log_z(rm, w[n], float(a), 30_000 if runslow else 20_000, seed=100 * n + j)
            r_demo = float(rm.reward(w[n], u[n:n + 1], torch.tensor([a], dtype=torch.float64)))
            eo, ed = (r_demo - ll_opt[j, n]) - log_z, (r_demo - ll_demo[j, n]) - log_z
            err_o.append(eo)
            err_d.append(ed)
            print(f"window {n} α={a:+.3f}: IS log Z {log_z:.4f} ± {se:.4f} (ESS {ess:.0f}); optimum {eo:+.4f}, "
                  f"demo {ed:+.4f} nats")
            assert se < 0.02
    err_o, err_d = np.abs(err_o), np.abs(err_d)
    print(f"worst |log Z error| over {len(err_o)} (window, α): optimum {err_o.max():.4f}, demo {err_d.max():.4f} nats")
    assert err_o.max() <= 0.1
