"""Point-mass double integrator in the road frame.

State ``s = (x, y, vx, vy)`` [m, m, m/s, m/s], action ``u = (ax, ay)`` [m/s^2], exact
zero-order-hold discretisation at step ``dt`` [s]::

    p_{t+1} = p_t + v_t dt + 1/2 a_t dt^2
    v_{t+1} = v_t + a_t dt

The states after T actions are affine in the flattened action vector
``u = [ax_0, ay_0, ..., ax_{T-1}, ay_{T-1}]`` (length d = 2T):
``s_{t+1} = free_t(s_0) + J_t u`` with a constant Jacobian ``J`` of shape (T, 4, d).
"""

from __future__ import annotations

import functools

import torch

__all__ = [
    "DT",
    "transition_matrices",
    "state_jacobian",
    "free_response",
    "rollout",
    "recover_actions",
]

DT = 0.2  # [s] time step at 5 Hz


def transition_matrices(dt: float = DT, dtype=torch.float64):
    """Return ``(A, B)``: (4, 4) state and (4, 2) input matrices of the discretised system."""
    A = torch.eye(4, dtype=dtype)
    A[0, 2] = dt
    A[1, 3] = dt
    B = torch.zeros(4, 2, dtype=dtype)
    B[0, 0] = B[1, 1] = 0.5 * dt * dt
    B[2, 0] = B[3, 1] = dt
    return A, B


@functools.lru_cache(maxsize=32)
def _jacobian_cached(T: int, dt: float):
    A, B = transition_matrices(dt)
    J = torch.zeros(T, 4, 2 * T, dtype=torch.float64)
    powers = [torch.eye(4, dtype=torch.float64)]
    for _ in range(T):
        powers.append(A @ powers[-1])
    for t in range(T):
        for k in range(t + 1):
            J[t, :, 2 * k : 2 * k + 2] = powers[t - k] @ B
    return J, torch.stack(powers[1 : T + 1])  # (T, 4, d), (T, 4, 4)


def state_jacobian(T: int, dt: float = DT, dtype=torch.float64) -> torch.Tensor:
    """Constant Jacobian (T, 4, 2T) of the states after each of T actions w.r.t. ``u``."""
    return _jacobian_cached(int(T), float(dt))[0].to(dtype)


def free_response(s0: torch.Tensor, T: int, dt: float = DT) -> torch.Tensor:
    """States (..., T, 4) reached from ``s0`` (..., 4) with zero actions."""
    Phi = _jacobian_cached(int(T), float(dt))[1].to(s0.dtype)
    return torch.einsum("tij,...j->...ti", Phi, s0)


def rollout(s0: torch.Tensor, u: torch.Tensor, dt: float = DT) -> torch.Tensor:
    """States after each action.

    Parameters
    ----------
    s0 : (..., 4) initial states [m, m, m/s, m/s].
    u : (..., T, 2) actions [m/s^2] or flattened (..., 2T).

    Returns
    -------
    (..., T, 4) states s_1 .. s_T.
    """
    if u.shape[-1] != 2:
        u = u.reshape(*u.shape[:-1], -1, 2)
    T = u.shape[-2]
    J = state_jacobian(T, dt, u.dtype)
    return free_response(s0, T, dt) + torch.einsum("tid,...d->...ti", J, u.reshape(*u.shape[:-2], -1))


def recover_actions(states: torch.Tensor, dt: float = DT, velocity_weight: float = 0.5):
    """Action sequence that best reproduces an observed state sequence.

    Holds the first state fixed and solves the linear least-squares problem
    ``min_u sum_t |p_t(u) - p_t|^2 + w^2 |v_t(u) - v_t|^2`` for t = 1 .. H-1 (w =
    ``velocity_weight`` [s], which makes velocity errors comparable to position errors).

    Parameters
    ----------
    states : (N, H, 4) observed (smoothed) states [m, m, m/s, m/s].

    Returns
    -------
    actions : (N, H-1, 2) [m/s^2]
    residual : (N,) RMS position residual [m] of the reconstruction.
    """
    if states.dim() != 3 or states.shape[-1] != 4:
        raise ValueError(f"recover_actions: states must be (N, H, 4), found {tuple(states.shape)}")
    N, H, _ = states.shape
    if H < 2:
        raise ValueError(f"recover_actions: need at least 2 frames, found {H}")
    T = H - 1
    J = state_jacobian(T, dt, states.dtype)  # (T, 4, d)
    w = torch.tensor([1.0, 1.0, velocity_weight, velocity_weight], dtype=states.dtype)
    Jw = (J * w[None, :, None]).reshape(T * 4, 2 * T)
    target = (states[:, 1:] - free_response(states[:, 0], T, dt)) * w  # (N, T, 4)
    sol = torch.linalg.lstsq(Jw.expand(N, -1, -1), target.reshape(N, -1, 1)).solution[..., 0]
    pred = rollout(states[:, 0], sol, dt)
    residual = (pred[..., :2] - states[:, 1:, :2]).pow(2).sum(-1).mean(-1).sqrt()
    return sol.reshape(N, T, 2), residual
