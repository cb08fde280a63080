"""The features of the ego's own motion (no neighbour involved; all quadratic in ``y_t``):
effort (R_0), and speed tracking, longitudinal, jerk and lateral comfort (R_i). Each class holds
its standardisation scale with units; both registries use them."""

from __future__ import annotations

from svo_infer.model.reward.features import AX, AX_PREV, AY, AY_PREV, R0, RI, VX, Feature

__all__ = ["Effort", "Speed", "Accel", "Jerk", "Lateral"]


class Effort(Feature):
    """``-(ax² + ay²) / A0²``: action effort, α-independent (keeps the MaxEnt law proper)."""

    name, group, default_weight = "effort", R0, 5.0
    components, quadratic = (AX, AY), True
    A0 = 1.0  # [m/s^2] effort scale

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / self.A0**2
        value = -c * (v.ax**2 + v.ay**2)
        if not derivatives:
            return value, None, None
        return value, {AX: -2 * c * v.ax, AY: -2 * c * v.ay}, {(AX, AX): -2 * c, (AY, AY): -2 * c}


class Speed(Feature):
    """``-((vx - v_des) / SIGMA_V)²``: tracking of the desired speed."""

    name, group, default_weight = "speed", RI, 4.0
    components, quadratic = (VX,), True
    SIGMA_V = 5.0  # [m/s] speed-tracking scale

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / self.SIGMA_V**2
        r = v.vx - ctx.desired_speed[:, None]
        value = -c * r**2
        if not derivatives:
            return value, None, None
        return value, {VX: -2 * c * r}, {(VX, VX): -2 * c}


class Accel(Feature):
    """``-(ax / SIGMA_A)²``: longitudinal comfort."""

    name, group, default_weight = "accel", RI, 1.0
    components, quadratic = (AX,), True
    SIGMA_A = 2.0  # [m/s^2] longitudinal acceleration comfort

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / self.SIGMA_A**2
        value = -c * v.ax**2
        if not derivatives:
            return value, None, None
        return value, {AX: -2 * c * v.ax}, {(AX, AX): -2 * c}


class Jerk(Feature):
    """``-|a_t - a_{t-1}|² / (dt SIGMA_J)²``: jerk comfort."""

    name, group, default_weight = "jerk", RI, 0.25
    components, quadratic = (AX, AY, AX_PREV, AY_PREV), True
    SIGMA_J = 5.0  # [m/s^3] jerk comfort

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / (ctx.dt * self.SIGMA_J) ** 2
        jx, jy = v.ax - v.ax_prev, v.ay - v.ay_prev
        value = -c * (jx**2 + jy**2)
        if not derivatives:
            return value, None, None
        grad = {AX: -2 * c * jx, AX_PREV: 2 * c * jx, AY: -2 * c * jy, AY_PREV: 2 * c * jy}
        hess = {}
        for a, b in ((AX, AX_PREV), (AY, AY_PREV)):
            hess[a, a] = hess[b, b] = -2 * c
            hess[a, b] = 2 * c
        return value, grad, hess


class Lateral(Feature):
    """``-(ay / SIGMA_AY)²``: lateral comfort."""

    name, group, default_weight = "lateral", RI, 1.0
    components, quadratic = (AY,), True
    SIGMA_AY = 1.0  # [m/s^2] lateral acceleration comfort

    def evaluate(self, v, ctx, derivatives=True):
        c = 1.0 / self.SIGMA_AY**2
        value = -c * v.ay**2
        if not derivatives:
            return value, None, None
        return value, {AY: -2 * c * v.ay}, {(AY, AY): -2 * c}
