"""Constraints are not preferences: recorded actions that sit at a physical or safety bound.

A driver braking as hard as the gap to its leader forces, or accelerating at the vehicle's
limit, is not choosing that action under its reward: the action is the bound. Scored as a
MaxEnt choice such steps read as preference (braking hard behind a slow leader looks like
disregard for one's own speed, i.e. a large α). :class:`ConstraintRule` flags them, and a
likelihood built with ``LikelihoodSpec(censor=ConstraintRule(), scoring="first-action")``
leaves them out of the likelihood (their windows get likelihood power 0), counted and
reported — never dropped silently.

The safety bound is the Intelligent Driver Model's interaction term with tight parameters
(Treiber et al. 2000; the same form the simulator's safety layer uses):
``a_safe = a_max (1 − (s*/s)²)``, ``s* = s0 + max(0, v T + v Δv / (2 √(a_max b)))``, with ``s``
the bumper gap to the same-lane leader and ``Δv = v − v_leader``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["ConstraintRule"]


@dataclass(frozen=True)
class ConstraintRule:
    """When a window's first recorded action is a bound rather than a choice.

    Parameters
    ----------
    accel_max : float
        [m/s²] longitudinal acceleration at or above which the action is the vehicle's limit.
    brake_max : float
        [m/s²] deceleration (positive number) at or beyond which the action is the braking limit.
    safety_T, safety_s0, safety_a_max, safety_b : float
        IDM safe-following bound: time headway [s], standstill gap [m], maximum acceleration and
        comfortable deceleration [m/s²].
    tolerance : float
        [m/s²] a recorded ax within this of a binding safety bound (a_safe < ``binding``) is the bound.
    binding : float
        [m/s²] the safety bound binds when it is below this (the driver would otherwise go faster).
    lateral_margin : float
        [m] a neighbour is in the ego's lane when |Δy| < (W_e + W_k)/2 + lateral_margin.
    """

    accel_max: float = 3.5
    brake_max: float = 8.0
    safety_T: float = 0.8
    safety_s0: float = 1.5
    safety_a_max: float = 2.0
    safety_b: float = 3.0
    tolerance: float = 0.15
    binding: float = 0.5
    lateral_margin: float = 0.3

    def safety_bound(self, windows) -> torch.Tensor:
        """IDM safe-following acceleration (N,) [m/s²] at each window's first frame (+inf
        without a same-lane leader)."""
        s0 = windows.states[:, 0]  # (N, 4) x, y, vx, vy
        nb = windows.neighbours[:, :, 0]  # (N, K, 4)
        mask = windows.neighbour_mask[:, :, 0]
        Le, We = windows.ego_size[:, 0:1], windows.ego_size[:, 1:2]
        Lk, Wk = windows.neighbour_size[..., 0], windows.neighbour_size[..., 1]
        dx = nb[..., 0] - s0[:, None, 0]
        dy = (nb[..., 1] - s0[:, None, 1]).abs()
        lead = mask & (dx > 0) & (dy < 0.5 * (We + Wk) + self.lateral_margin)
        gap = torch.where(lead, dx - 0.5 * (Le + Lk), torch.full_like(dx, math.inf))
        k = gap.argmin(-1)
        rows = torch.arange(len(gap))
        s = gap[rows, k]
        v = s0[:, 2]
        dv = v - nb[rows, k, 2]
        s_star = self.safety_s0 + torch.clamp(v * self.safety_T + v * dv / (2 * math.sqrt(self.safety_a_max * self.safety_b)),
                                              min=0.0)
        a_safe = self.safety_a_max * (1 - (s_star / s.clamp(min=0.1)) ** 2)
        return torch.where(torch.isfinite(s), a_safe, torch.full_like(s, math.inf))

    def flags(self, windows) -> dict:
        """Per window (N,) bool: ``at_accel_limit``, ``at_brake_limit``, ``at_safety_bound`` and
        their union ``censored``, for the window's first recorded longitudinal action."""
        ax = windows.actions[:, 0, 0]
        a_safe = self.safety_bound(windows)
        out = {
            "at_accel_limit": ax >= self.accel_max,
            "at_brake_limit": ax <= -self.brake_max,
            "at_safety_bound": (a_safe < self.binding) & ((ax - a_safe).abs() <= self.tolerance),
        }
        out["censored"] = out["at_accel_limit"] | out["at_brake_limit"] | out["at_safety_bound"]
        return out

    def to_dict(self) -> dict:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}
