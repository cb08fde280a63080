"""Synthetic windows for likelihood and sampler tests (no data files needed)."""

from __future__ import annotations

import numpy as np
import torch

from svo_infer.data.containers import Windows
from svo_infer.data.dynamics import recover_actions, rollout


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


def _optimum_actions(reward, windows, alpha, steps=50, step_weights=None, theta=None):
    """u*(α) per window by damped Newton on ``R_α`` from the demonstration
    (``step_weights``: optional (N, T) per-step weights w_t of the reward; ``theta``: optional
    feature weights, (F,) or one row per window (N, F), instead of the reward's).

    Returns (u_star (N, d), A (N, d, d)) with A = −H(u*) = −∇²R_α(u*) (symmetrised).
    """
    from svo_infer.model.reward import group_matrix, trig_combine

    theta = reward.weight_vector() if theta is None else torch.as_tensor(theta, dtype=torch.float64)
    alpha = torch.as_tensor(alpha, dtype=torch.float64).expand(len(windows))
    G = group_matrix(torch.ones(len(reward.features), dtype=torch.float64), reward.features) * theta[..., None, :]
    G = G.expand(len(windows), *G.shape[-2:])  # (N, 3, F): feature sums → group sums, per window
    coef = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)  # (N, 3)
    u = windows.flat_actions().clone()

    def neg_hess_grad(u):
        D = reward.derivatives(windows, u, step_weights=step_weights)
        g = torch.einsum("ngf,nfd->ngd", G, D.grad)
        h = torch.einsum("ngf,nfde->ngde", G, D.hess)
        return -trig_combine(h, alpha[None])[0], trig_combine(g, alpha[None])[0]

    def reward_at(u):  # R_α(u) (N,)
        groups = torch.einsum("ngf,nf->ng", G, reward.values(windows, u, step_weights))
        return (coef * groups).sum(-1)

    for _ in range(steps):
        A, g = neg_hess_grad(u)
        lam, V = torch.linalg.eigh(A)
        step = V @ ((V.transpose(-1, -2) @ g[..., None])[..., 0] / lam.clamp(min=1e-3))[..., None]
        step = step[..., 0]
        r0 = reward_at(u)
        t = torch.ones(len(windows), dtype=torch.float64)
        for _ls in range(30):
            ok = reward_at(u + t[:, None] * step) >= r0 - 1e-12
            if ok.all():
                break
            t = torch.where(ok, t, 0.5 * t)
        u = u + t[:, None] * step
        if step.abs().max() < 1e-11:
            break
    A, g = neg_hess_grad(u)
    return u, A, g


def with_actions(windows, u) -> Windows:
    """A copy of ``windows`` whose ego follows actions u (N, d) from the same initial state."""
    from dataclasses import replace

    s0 = windows.states[:, 0]
    states = torch.cat([s0[:, None], rollout(s0, u, windows.dt)], 1)
    actions, res = recover_actions(states, windows.dt)
    return replace(windows, states=states, actions=actions, residual=res)


def laplace_windows(base: Windows, alpha, reward=None, seed=0, return_opt=False, step_weights=None,
                    beta=1.0):
    """Windows whose actions are drawn from the model's Laplace Gaussian at α.

    For each window context of ``base`` (initial state, neighbours, sizes, desired speed):
    u* = argmax_u R_α(u) (damped Newton), A = −H(u*), u ~ N(u*, (βA)⁻¹) (the reward scaled by
    the rationality β, a number or (N,); 1: the paper's model); the ego's states are re-rolled from the same
    initial state with these actions.
    """
    from svo_infer.model.reward import RewardModel

    reward = reward or RewardModel()
    alpha = torch.as_tensor(alpha, dtype=torch.float64).expand(len(base))
    u_star, A, _ = _optimum_actions(reward, base, alpha, step_weights=step_weights)
    L = torch.linalg.cholesky(A)
    g = torch.Generator().manual_seed(int(seed))
    z = torch.randn(len(base), A.shape[-1], 1, dtype=torch.float64, generator=g)
    # u = u* + L^{-T} z has covariance (L L^T)^{-1} = A^{-1}
    scale = torch.as_tensor(beta, dtype=torch.float64).reshape(-1, 1).expand(len(base), 1).sqrt()
    u = u_star + torch.linalg.solve_triangular(L.transpose(-1, -2), z, upper=True)[..., 0] / scale
    out = with_actions(base, u)
    return (out, u, u_star, A) if return_opt else out


def is_log_z(rm, w1, alpha, n_samples, seed, nu=6.0, inflate=1.3):
    """log Z(α) of one window by importance sampling (proposal: a multivariate t at the Laplace
    Gaussian of the optimum, its covariance inflated by ``inflate``²); returns (log Z, its
    delta-method s.e., the ESS)."""
    import math

    import scipy.stats

    a = torch.tensor([alpha], dtype=torch.float64)
    u_star, A, _ = _optimum_actions(rm, w1, a)
    cov = np.linalg.inv(A[0].numpy()) * inflate**2
    q = scipy.stats.multivariate_t(loc=u_star[0].numpy(), shape=cov, df=nu)
    x = q.rvs(size=n_samples, random_state=np.random.default_rng(seed))
    reps = w1[np.zeros(n_samples, dtype=np.int64)]
    R = rm.reward(reps, torch.as_tensor(x), a.expand(n_samples)).numpy()
    logw = R - q.logpdf(x)
    m = logw.max()
    wts = np.exp(logw - m)
    se = wts.std() / math.sqrt(n_samples) / wts.mean()
    return m + math.log(wts.mean()), se, wts.sum() ** 2 / (wts**2).sum()
