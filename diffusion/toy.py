"""A small, seeded generator of prediction clips whose futures depend on the target's SVO.

Stand-in for the project simulator (``svo_infer.sim``) while it is written. Scene: a
target in lane y = 0 and an ego in the left lane (y = 3.5 m) slightly ahead that, in 80 % of
clips, merges in front of the target during the future (its plan says so). The target's
longitudinal response is set by its SVO α ∈ [0, π/2]:

    A = urgency · (0.6 cos α − 2.0 sin α)   [m/s²]   (ego merges)
    A = 0.2 cos α                           [m/s²]   (ego stays in its lane)

ramped in with a 0.6 s time constant: a high-α (prosocial/altruistic) target yields —
decelerates — and a low-α (individualistic) one keeps its speed or accelerates. ``urgency``
∈ [0.3, 1] grows as the gap to the merging ego shrinks. Lateral variety independent of α: in
25 % of clips the target changes to the right lane (y = −3.5 m) during the future; otherwise
it wobbles within its lane. Two neighbours (a leader in the target's lane and a vehicle in
the right lane), each present with probability 0.7. The history carries (almost) no
information about α, so a predictor can only know it from the SVO posterior.
"""

from __future__ import annotations

import numpy as np
import torch

from svo_infer import Clips

__all__ = ["make_toy_clips", "toy_posterior_draws", "LANE_WIDTH"]

LANE_WIDTH = 3.5  # [m]


def _smoothstep(z):
    z = np.clip(z, 0.0, 1.0)
    return z * z * (3 - 2 * z)


def _states(x, y, dt):
    """(…, T, 6) states from positions by finite differences."""
    vx, vy = np.gradient(x, dt, axis=-1), np.gradient(y, dt, axis=-1)
    ax, ay = np.gradient(vx, dt, axis=-1), np.gradient(vy, dt, axis=-1)
    return np.stack([x, y, vx, vy, ax, ay], -1)


def make_toy_clips(
    n: int,
    seed: int = 0,
    history_len: int = 15,
    future_len: int = 25,
    dt: float = 0.2,
    noise: float = 0.03,
):
    """Generate ``n`` toy merge clips.

    Parameters
    ----------
    n : int
        Number of clips.
    seed : int, default 0
    history_len, future_len : int, default 15, 25
        Frames of history and future.
    dt : float, default 0.2
        Time step [s].
    noise : float, default 0.03
        SD [m] of the position noise on the target's future (the ground truth).

    Returns
    -------
    clips : Clips
        Float64 clips in the road frame (K = 2 neighbours).
    alpha : (n,) numpy array
        The true SVO angle of each target [rad], uniform on [0, π/2].
    """
    if n < 1:
        raise ValueError(f"make_toy_clips: n must be >= 1, found {n}")
    rng = np.random.default_rng(seed)
    T = history_len + future_len
    tau = (np.arange(T) - (history_len - 1)) * dt  # 0 at the last history frame
    alpha = rng.uniform(0.0, np.pi / 2, n)

    # --- target, longitudinal
    v0 = rng.uniform(22.0, 30.0, n)
    a_hist = rng.normal(0.0, 0.2, n)
    gap = rng.uniform(3.0, 20.0, n)
    merges = rng.random(n) < 0.8
    urgency = np.clip((25.0 - gap) / 20.0, 0.3, 1.0)
    A = np.where(merges, urgency * (0.6 * np.cos(alpha) - 2.0 * np.sin(alpha)), 0.2 * np.cos(alpha))
    fut = np.clip(tau, 0, None)[None, :]
    acc = a_hist[:, None] * np.where(tau < 0, 1.0, np.exp(-fut / 1.0)) + A[:, None] * (
        1 - np.exp(-fut / 0.6)
    )
    # integrate the double integrator from the first frame (speed at tau=0 is v0)
    v = v0[:, None] + np.concatenate([np.zeros((n, 1)), np.cumsum(acc[:, :-1], 1) * dt], 1)
    v = v - (v[:, history_len - 1] - v0)[:, None]
    v = np.clip(v, 0.0, None)
    x0 = rng.uniform(0.0, 300.0, n)
    x = np.concatenate([np.zeros((n, 1)), np.cumsum(v[:, :-1], 1) * dt], 1)
    x = x - x[:, history_len - 1 : history_len] + x0[:, None]

    # --- target, lateral
    change = rng.random(n) < 0.25
    t_start = rng.uniform(0.0, 2.0, n)
    amp = rng.uniform(0.0, 0.3, n)
    period = rng.uniform(4.0, 8.0, n)
    phase = rng.uniform(0, 2 * np.pi, n)
    y = amp[:, None] * np.sin(2 * np.pi * tau[None] / period[:, None] + phase[:, None])
    y = y - np.where(
        change[:, None], LANE_WIDTH * _smoothstep((tau[None] - t_start[:, None]) / 3.0), 0.0
    )
    target = _states(x, y, dt)

    # --- ego: left lane, ahead, merging in front of the target
    ve = v0 + rng.uniform(-2.0, 2.0, n)
    xe = x0[:, None] + gap[:, None] + ve[:, None] * tau[None]
    t_merge = rng.uniform(-0.5, 1.0, n)
    ye = LANE_WIDTH * (
        1 - np.where(merges[:, None], _smoothstep((tau[None] - t_merge[:, None]) / 3.0), 0.0)
    )
    ego = _states(xe, ye, dt)

    # --- neighbours: leader in the target lane, a vehicle in the right lane
    lead_x = (
        x0[:, None]
        + rng.uniform(40.0, 70.0, n)[:, None]
        + (v0 + rng.uniform(-1, 1, n))[:, None] * tau[None]
    )
    lead_y = np.zeros_like(lead_x)
    right_x = (
        x0[:, None]
        + rng.uniform(-30.0, 30.0, n)[:, None]
        + (v0 + rng.uniform(-3, 3, n))[:, None] * tau[None]
    )
    right_y = np.full_like(right_x, -LANE_WIDTH)
    nb = np.stack([_states(lead_x, lead_y, dt), _states(right_x, right_y, dt)], 1)
    present = rng.random((n, 2)) < 0.7
    nb_hist = nb[:, :, :history_len] * present[:, :, None, None]
    nb_mask = np.repeat(present[:, :, None], history_len, 2)

    target_future = target[:, history_len:, :2] + rng.normal(0.0, noise, (n, future_len, 2))
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)  # noqa: E731
    clips = Clips(
        target_history=t(target[:, :history_len]),
        target_future=t(target_future),
        ego_history=t(ego[:, :history_len]),
        ego_future=t(ego[:, history_len:, :2]),
        neighbour_history=t(nb_hist),
        neighbour_mask=torch.as_tensor(nb_mask),
        recording=np.array([f"toy{seed}"] * n),
        target_id=np.arange(n),
        ego_id=np.arange(n) + 100000,
        start_frame=np.zeros(n, dtype=np.int64),
        t0=np.full(n, (history_len - 1) * dt),
        dt=dt,
        report={"generated": n},
    )
    return clips, alpha


def toy_posterior_draws(alpha, draws: int = 200, sd=(0.05, 0.25), seed: int = 0) -> np.ndarray:
    """Synthetic posterior draws around the true α: N(α_i, σ_i²) with σ_i ~ U(sd).

    Returns an (N, draws) array [rad] — the same layout ``svo_infer`` hands over. ``sd`` may
    be a float (every clip the same σ) or a (low, high) pair.
    """
    rng = np.random.default_rng(seed)
    alpha = np.asarray(alpha, dtype=float)
    if np.ndim(sd) == 0:
        sig = np.full(alpha.shape, float(sd))
    else:
        sig = rng.uniform(sd[0], sd[1], alpha.shape)
    return alpha[:, None] + sig[:, None] * rng.standard_normal((alpha.shape[0], draws))
