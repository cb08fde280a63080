"""The frame every reward feature is written in: the local variable ``y_t`` with its component
indices, the window data features read (:class:`FeatureContext`) and the :class:`Feature` base
class (value, gradient and Hessian of one per-step feature w.r.t. ``y_t``).

The concrete features are in :mod:`svo_infer.model.reward.ego_features` (the ego's own motion)
and :mod:`svo_infer.model.reward.neighbour_features` (its relation to the neighbours).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

__all__ = [
    "LOCAL_DIM",
    "X",
    "Y",
    "VX",
    "VY",
    "AX",
    "AY",
    "AX_PREV",
    "AY_PREV",
    "R0",
    "RI",
    "RG",
    "LocalVariable",
    "FeatureContext",
    "Feature",
]

# ---------------------------------------------------------------------------- local variable
LOCAL_DIM = 8  # x, y, vx, vy (after the action), ax, ay, ax_prev, ay_prev
X, Y, VX, VY, AX, AY, AX_PREV, AY_PREV = range(LOCAL_DIM)  # component indices of y_t
R0, RI, RG = 0, 1, 2  # feature groups: R_0 (α-independent), R_i (own), R_g (others)


class LocalVariable(NamedTuple):
    """The components of the local variable ``y_t`` (each (N, T)), in :data:`LOCAL_DIM` order.

    x, y : ego position after the action [m]; vx, vy : ego velocity after the action [m/s];
    ax, ay : the action a_t [m/s²]; ax_prev, ay_prev : the previous action a_{t-1} [m/s²].
    """

    x: torch.Tensor
    y: torch.Tensor
    vx: torch.Tensor
    vy: torch.Tensor
    ax: torch.Tensor
    ay: torch.Tensor
    ax_prev: torch.Tensor
    ay_prev: torch.Tensor


@dataclass(frozen=True)
class FeatureContext:
    """The window data features read, built once per call by :meth:`from_windows`.

    Attributes
    ----------
    neighbours : (N, T, K, 4) neighbours' states (x [m], y [m], vx [m/s], vy [m/s]) at the
        frame each action reaches (frames 1..T of the window).
    mask : (N, T, K) 1.0 where the neighbour is present at that frame, else 0.0 (dtype of y).
    ego_size : (N, 2) ego length and width [m].
    neighbour_size : (N, K, 2) neighbours' lengths and widths [m].
    half_length : (N, 1, K) ``(L_e + L_k) / 2`` [m] (broadcasts against (N, T, K)).
    half_width : (N, 1, K) ``(W_e + W_k) / 2`` [m].
    desired_speed : (N,) the ego's desired speed [m/s].
    dt : float, the step [s].
    """

    neighbours: torch.Tensor
    mask: torch.Tensor
    ego_size: torch.Tensor
    neighbour_size: torch.Tensor
    half_length: torch.Tensor
    half_width: torch.Tensor
    desired_speed: torch.Tensor
    dt: float

    @classmethod
    def from_windows(cls, windows, dtype=torch.float64) -> FeatureContext:
        """The context of ``windows`` (N windows, H = T + 1 frames); ``dtype`` of the mask."""
        Le, We = windows.ego_size[:, 0], windows.ego_size[:, 1]
        Lk, Wk = windows.neighbour_size[..., 0], windows.neighbour_size[..., 1]  # (N, K)
        return cls(
            neighbours=windows.neighbours[:, :, 1:].transpose(1, 2),
            mask=windows.neighbour_mask[:, :, 1:].transpose(1, 2).to(dtype),
            ego_size=windows.ego_size,
            neighbour_size=windows.neighbour_size,
            half_length=(0.5 * (Le[:, None] + Lk))[:, None],
            half_width=(0.5 * (We[:, None] + Wk))[:, None],
            desired_speed=windows.desired_speed,
            dt=windows.dt,
        )

    def take(self, idx, slots: int | None = None) -> FeatureContext:
        """The context of windows ``idx`` (rows gathered; e.g. one row per (α, window) element),
        optionally with only the first ``slots`` neighbour slots (exact when the others are
        absent in every gathered row: absent neighbours contribute exactly 0)."""
        k = slice(None) if slots is None else slice(0, int(slots))
        return FeatureContext(self.neighbours[idx][:, :, k], self.mask[idx][:, :, k], self.ego_size[idx],
                              self.neighbour_size[idx][:, k], self.half_length[idx][..., k],
                              self.half_width[idx][..., k], self.desired_speed[idx], self.dt)

    def offsets(self, v: LocalVariable):
        """``Δx, Δy`` (N, T, K) [m]: the ego's position minus each neighbour's."""
        return v.x[..., None] - self.neighbours[..., 0], v.y[..., None] - self.neighbours[..., 1]


# ---------------------------------------------------------------------------- features
class Feature:
    """One per-step reward feature ``φ(y_t)``: its name, group, default weight and derivatives.

    A subclass sets the class attributes below, documents its standardisation scales as
    class attributes with units, and implements :meth:`evaluate`. Instances are registered in
    an ordered tuple (:data:`FEATURE_SPECS` or a copy given to ``RewardModel(features=...)``).

    Attributes
    ----------
    name : str
        Unique name (the key of the feature's weight θ_f).
    group : int
        0 = R_0 (α-independent), 1 = R_i (the driver's own), 2 = R_g (what it does to others).
    default_weight : float
        The documented default θ_f (dimensionless; features are standardised).
    components : tuple of int
        The local-variable components (:data:`X`, ..., :data:`AY_PREV`) φ depends on; its
        gradient and Hessian are zero elsewhere.
    quadratic : bool
        True if φ is quadratic in ``y_t`` with a Hessian that depends neither on ``y_t`` nor on
        the window data (only on dt and the scales): :meth:`RewardModel.derivatives` then maps
        it to ``u`` once per batch instead of once per window.
    """

    name: str = ""
    group: int = RI
    default_weight: float = 1.0
    components: tuple[int, ...] = ()
    quadratic: bool = False

    def evaluate(self, v: LocalVariable, ctx: FeatureContext, derivatives: bool = True):
        """Per-step value and, if ``derivatives``, its gradient and Hessian w.r.t. ``y_t``.

        Parameters
        ----------
        v : LocalVariable, components (N, T) each.
        ctx : FeatureContext of the same N windows.
        derivatives : bool
            False: only the value, computed by the same expressions (differentiable by autograd).

        Returns
        -------
        value : (N, T) tensor, φ at every step (dimensionless).
        grad : dict ``{component: (N, T) tensor or float}`` — the nonzero entries of ∂φ/∂y_t
            (None if not ``derivatives``).
        hess : dict ``{(a, b): (N, T) tensor or float}`` — the nonzero entries of ∂²φ/∂y_t²,
            each unordered pair once (the other triangle is mirrored; None if not
            ``derivatives``).
        """
        raise NotImplementedError

    def local(self, y: torch.Tensor, ctx: FeatureContext):
        """Dense per-step value (N, T), gradient (N, T, 8) and Hessian (N, T, 8, 8) at ``y`` (N, T, 8)."""
        value, grad, hess = self.evaluate(LocalVariable(*y.unbind(-1)), ctx)
        g = y.new_zeros(*y.shape[:-1], LOCAL_DIM)
        h = y.new_zeros(*y.shape[:-1], LOCAL_DIM, LOCAL_DIM)
        _scatter(g, h, grad, hess)
        return value, g, h

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, group={self.group})"

    def __eq__(self, other) -> bool:  # by value, so copies of a model compare equal
        return type(self) is type(other) and vars(self) == vars(other)

    def __hash__(self) -> int:
        return hash((type(self), tuple(sorted(vars(self).items()))))


def _scatter(g: torch.Tensor, h: torch.Tensor, grad: dict, hess: dict) -> None:
    """Write sparse derivative entries into g (..., 8) and h (..., 8, 8), mirroring the Hessian."""
    for a, val in grad.items():
        g[..., a] = val
    for (a, b), val in hess.items():
        h[..., a, b] = val
        if a != b:
            h[..., b, a] = val
