r"""Receding-horizon MaxEnt planning with the estimator's reward family.

At every simulation step (dt = 0.2 s) each controlled driver plans ``T = 14`` actions (the
estimator's window length H = 15 frames) by maximising

.. math::  R_\alpha(u) = R_0(u) + \cos\alpha\,R_i(u) + \sin\alpha\,R_g(u)

(:class:`svo_infer.model.reward.RewardModel`, the very definition the estimator uses) given its
current state, its previous acceleration (for the jerk term) and the other vehicles'
constant-velocity predictions over the horizon, then draws the plan from the Laplace
(MaxEnt) Gaussian ``N(u*, (−H)⁻¹)`` and applies its first action.

Lateral motion. The reward family has no lane-keeping term, so a MaxEnt draw of the lateral
actions would random-walk across lanes. The simulator therefore prescribes each driver's
lateral path (lane keeping, or a minimum-jerk lane change; see :mod:`svo_infer.sim.core`)
and the planner optimises and samples the LONGITUDINAL actions ``ax`` conditional on the
prescribed lateral actions ``ay``: the optimum of ``R_α`` over the ``ax`` sub-vector and
the exact conditional MaxEnt Gaussian ``N(u_x*, (−H_xx)⁻¹)`` of the Laplace law. (Pass
``free_lateral=True`` to :func:`maxent_plan` to optimise and sample all of ``u``.)

Newton: ``u ← u + s·(−H)⁻¹ g`` with the step ``s`` chosen by a vectorised backtracking
search over ``s ∈ {1, ½, ¼, ⅛}`` (the best value of ``R_α`` among them; ``s = 0`` when none
improves). ``−H`` is positive definite for the default weights (the α-independent effort
term ``R_0``); where it is not, its eigenvalues are floored at :data:`EIG_FLOOR` and the
event is counted in the returned diagnostics.
"""

from __future__ import annotations

import numpy as np
import torch

from svo_infer.data.containers import Windows
from svo_infer.data.dynamics import rollout
from svo_infer.model.reward import RewardModel

__all__ = ["maxent_plan", "plan_windows", "EIG_FLOOR"]

EIG_FLOOR = 1e-3  # [1/(m/s^2)^2] eigenvalue floor of −H (counted when used)
_STEPS = (1.0, 0.5, 0.25, 0.125)


def plan_windows(
    s0: torch.Tensor,
    a_prev: torch.Tensor,
    u: torch.Tensor,
    neighbours: torch.Tensor,
    neighbour_mask: torch.Tensor,
    neighbour_size: torch.Tensor,
    ego_size: torch.Tensor,
    desired_speed: torch.Tensor,
    dt: float = 0.2,
    vehicle_id=None,
) -> Windows:
    """A one-window-per-driver :class:`Windows` object for planning.

    s0 (N, 4) current states; a_prev (N, 2) last applied acceleration; u (N, 2T) the current
    plan; neighbours (N, K, T+1, 4) predicted neighbour states (frame 0 = now); mask (N, K,
    T+1); sizes (N, K, 2) and (N, 2) ``length, width`` [m]; desired_speed (N,) [m/s].
    ``states`` are the rollout of ``u`` from ``s0`` (only ``states[:, 0]`` enters the reward).
    """
    N = s0.shape[0]
    T = u.shape[1] // 2
    states = torch.cat([s0[:, None], rollout(s0, u, dt)], dim=1)
    vid = np.zeros(N, np.int64) if vehicle_id is None else np.asarray(vehicle_id, np.int64)
    return Windows(
        states=states,
        actions=u.reshape(N, T, 2).clone(),
        initial_accel=a_prev,
        neighbours=neighbours,
        neighbour_mask=neighbour_mask,
        neighbour_size=neighbour_size,
        ego_size=ego_size,
        desired_speed=desired_speed,
        residual=s0.new_zeros(N),
        recording=np.full(N, "plan"),
        vehicle_id=vid,
        start_frame=np.zeros(N, np.int64),
        end_frame=np.full(N, T, np.int64),
        t_end=np.full(N, T * dt),
        dt=dt,
    )


def _safe_precision(P: torch.Tensor):
    """Cholesky of −H (N, m, m); eigenvalue floor where it is not PD. Returns (L, n_floored)."""
    L, info = torch.linalg.cholesky_ex(P)
    bad = info != 0
    n_bad = int(bad.sum())
    if n_bad:
        lam, V = torch.linalg.eigh(P[bad])
        lam = lam.clamp_min(EIG_FLOOR)
        P = P.clone()
        P[bad] = (V * lam[..., None, :]) @ V.transpose(-1, -2)
        L = torch.linalg.cholesky(P)
    return L, n_bad


def maxent_plan(
    reward: RewardModel,
    windows: Windows,
    alpha: torch.Tensor,
    u0: torch.Tensor | None = None,
    *,
    newton_steps: int = 4,
    noise: float = 1.0,
    generator: torch.Generator | None = None,
    free_lateral: bool = False,
    weight_scale: torch.Tensor | None = None,
):
    """Optimise ``R_α`` over the plan and draw it from the Laplace (MaxEnt) Gaussian.

    Parameters
    ----------
    reward : the reward family.
    windows : N planning windows (:func:`plan_windows`).
    alpha : (N,) SVO angles [rad].
    u0 : (N, d) initial plan (default ``windows.flat_actions()``); with ``free_lateral=False``
        its ``ay`` entries are the prescribed lateral actions and are kept fixed.
    newton_steps : damped Newton iterations (batched over the N drivers).
    noise : scale of the MaxEnt draw; 1 = the model's own ``N(u*, (−H)⁻¹)``, 0 = the optimum.
    generator : torch random generator (determinism).
    free_lateral : optimise/sample all of ``u`` instead of ``ax`` only.
    weight_scale : (N, F) optional per-driver multipliers of the feature weights of ``R_α``
        (:meth:`RewardModel.angle_weights`; features in ``reward.feature_names`` order): each
        driver's own tastes. None: the reward's weights.

    Returns
    -------
    u_sample : (N, d) the drawn plan; u_opt : (N, d) the optimum; info : dict with
    ``floored`` (number of Hessians whose eigenvalues were floored) and ``reward_gain``
    (N,) ``R_α(u*) − R_α(u0)``.
    """
    u = (windows.flat_actions() if u0 is None else u0).detach().clone()
    N, d = u.shape
    idx = torch.arange(d) if free_lateral else torch.arange(0, d, 2)
    alpha = torch.as_tensor(alpha, dtype=u.dtype).reshape(N)
    ctx = _Context(reward, windows, alpha, weight_scale)
    floored = 0
    r_start = ctx.value(u)
    r_cur = r_start
    for _ in range(max(int(newton_steps), 0)):
        g, H = ctx.grad_hess(u)
        L, nb = _safe_precision(-H[:, idx][:, :, idx])
        floored += nb
        step = torch.cholesky_solve(g[:, idx, None], L)[..., 0]
        full = torch.zeros_like(u)
        best_u, best_r = u, r_cur
        for s in _STEPS:
            full[:, idx] = s * step
            cand = u + full
            r = ctx.value(cand)
            better = r > best_r
            best_u = torch.where(better[:, None], cand, best_u)
            best_r = torch.where(better, r, best_r)
        u, r_cur = best_u, best_r
    _, H = ctx.grad_hess(u)
    L, nb = _safe_precision(-H[:, idx][:, :, idx])
    floored += nb
    u_opt = u.clone()
    if noise > 0:
        z = torch.randn(N, len(idx), 1, dtype=u.dtype, generator=generator)
        eps = torch.linalg.solve_triangular(L.transpose(-1, -2), z, upper=True)[..., 0]
        u = u.clone()
        u[:, idx] = u[:, idx] + float(noise) * eps
    return u, u_opt, {"floored": floored, "reward_gain": (r_cur - r_start).detach()}


class _Context:
    """``R_α`` of fixed windows and angles: value, gradient and Hessian w.r.t. u
    (:meth:`RewardModel.combined` with :meth:`RewardModel.angle_weights`, times the optional
    (N, F) ``weight_scale``)."""

    def __init__(self, reward, windows, alpha, weight_scale=None):
        self.reward, self.windows = reward, windows
        self.w = reward.angle_weights(alpha.to(torch.float64))  # (N, F)
        if weight_scale is not None:
            ws = torch.as_tensor(weight_scale, dtype=self.w.dtype)
            if ws.shape != self.w.shape:
                raise ValueError(f"maxent_plan: weight_scale must have shape {tuple(self.w.shape)} "
                                 f"(drivers, features), found {tuple(ws.shape)}")
            self.w = self.w * ws

    def value(self, u):
        return self.reward.combined(self.windows, u, self.w)[0]

    def grad_hess(self, u):
        _, g, H = self.reward.combined(self.windows, u, self.w)
        return g, H
