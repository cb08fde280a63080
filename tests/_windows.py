"""Synthetic windows for likelihood and sampler tests (no data files needed)."""

from __future__ import annotations

import numpy as np
import torch

from svo_infer.data.containers import Windows
from svo_infer.dynamics import recover_actions, rollout


def synthetic_windows(n=8, H=15, K=3, seed=0, dt=0.2) -> Windows:
    """n windows: an ego in lane 0 with a leader, a follower and a merging car in lane +1."""
    g = torch.Generator().manual_seed(seed)
    dtype = torch.float64
    T = H - 1
    v0 = 10.0 + 5.0 * torch.rand(n, generator=g, dtype=dtype)
    s0 = torch.stack([torch.zeros(n, dtype=dtype), torch.zeros(n, dtype=dtype), v0,
                      torch.zeros(n, dtype=dtype)], -1)
    u = 0.4 * torch.randn(n, T, 2, generator=g, dtype=dtype)
    u[..., 1] *= 0.3
    ego = torch.cat([s0[:, None], rollout(s0, u, dt)], 1)
    nbs = []
    offsets = [(25.0, 0.0, 0.0), (-20.0, 0.0, 1.0), (8.0, 3.7, -1.5)]
    for k in range(K):
        ox, oy, dv = offsets[k % 3]
        nb0 = torch.stack([ox + 3 * torch.randn(n, generator=g, dtype=dtype),
                           torch.full((n,), oy, dtype=dtype), v0 + dv,
                           torch.zeros(n, dtype=dtype)], -1)
        nbu = 0.2 * torch.randn(n, T, 2, generator=g, dtype=dtype)
        nbu[..., 1] = 0.0
        nbs.append(torch.cat([nb0[:, None], rollout(nb0, nbu, dt)], 1))
    nb = torch.stack(nbs, 1)
    actions, res = recover_actions(ego, dt)
    return Windows(
        states=ego, actions=actions, initial_accel=torch.zeros(n, 2, dtype=dtype),
        neighbours=nb, neighbour_mask=torch.ones(n, K, H, dtype=torch.bool),
        neighbour_size=torch.tensor([4.5, 1.8], dtype=dtype).expand(n, K, 2).clone(),
        ego_size=torch.tensor([4.5, 1.8], dtype=dtype).expand(n, 2).clone(),
        desired_speed=torch.full((n,), 15.0, dtype=dtype), residual=res,
        recording=np.array(["synthetic"] * n), vehicle_id=np.arange(1, n + 1),
        start_frame=np.zeros(n, dtype=np.int64), end_frame=np.full(n, H - 1, dtype=np.int64),
        t_end=np.full(n, (H - 1) * dt), dt=dt,
    )
