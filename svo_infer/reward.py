r"""The SVO reward family shared by the estimator and the simulator.

For a window with initial state ``s_0``, actions ``u = [a_0, ..., a_{T-1}]`` (d = 2T) and
neighbours held at their observed trajectories, the reward of SVO angle alpha [rad] is

.. math::

    R_\alpha(u) = R_0(u) + \cos\alpha \, R_i(u) + \sin\alpha \, R_g(u),
    \qquad R_\bullet(u) = \sum_{t=0}^{T-1} \gamma^t w_t \sum_{f \in \bullet} \theta_f \phi_f(y_t)

where ``y_t = (x, y, vx, vy)_{t+1} ⊕ a_t ⊕ a_{t-1}`` is the step's local variable (affine in
``u``: ``y_t = c_t + M_t u``), ``γ`` the discount, ``w_t`` optional per-step weights (temporal
attention; 1 by default) and ``θ_f`` the feature weights.

Features (each dimensionless, standardised by a documented scale, twice differentiable):

=============  =====  ======================================================================
name           group  per-step value
=============  =====  ======================================================================
effort         R_0    ``-(ax^2 + ay^2) / A0^2``  (α-independent; keeps the MaxEnt law proper)
speed          R_i    ``-((vx - v_des) / SIGMA_V)^2``  speed tracking
accel          R_i    ``-(ax / SIGMA_A)^2``  longitudinal comfort
jerk           R_i    ``-|a_t - a_{t-1}|^2 / (dt SIGMA_J)^2``  jerk comfort
lateral        R_i    ``-(ay / SIGMA_AY)^2``  lateral comfort
proximity      R_g    ``-Σ_k exp(-Δx²/2ℓx² - Δy²/2ℓy²)``  safety margins to every neighbour
headway        R_g    ``-Σ_k ω(Δy) σ(Δx/2 m) exp(-gap⁺ / (τ v_k⁺ + s0))``  headway left to
                      followers in the lane the driver occupies or enters
lane_change    R_g    ``-(vy / SIGMA_VY)^2 Σ_k exp(-Δx² / 2 L_LC²)``  lateral motion near others
=============  =====  ======================================================================

``Δx, Δy`` are the ego's position minus the neighbour's [m]; ``ℓx = (L_e + L_k)/2 + D_X``,
``ℓy = (W_e + W_k)/2 + D_Y``; ``ω(Δy) = exp(-Δy²/2 LANE_SIGMA²)`` is a smooth same-lane weight;
``gap⁺ = softplus(Δx - (L_e + L_k)/2)``; ``v_k⁺ = softplus(vx_k)``.

Because ``R_α`` is linear in the feature values, :meth:`RewardModel.derivatives` returns the
value, gradient and Hessian of every feature w.r.t. ``u`` once per window; any α and any
weights θ then cost only a weighted sum (see :mod:`svo_infer.likelihood`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F

from .dynamics import free_response, state_jacobian

__all__ = ["FEATURES", "GROUPS", "RewardModel", "RewardDerivatives", "default_weights"]

FEATURES = ("effort", "speed", "accel", "jerk", "lateral", "proximity", "headway", "lane_change")
GROUPS = {"effort": 0, "speed": 1, "accel": 1, "jerk": 1, "lateral": 1,
          "proximity": 2, "headway": 2, "lane_change": 2}  # 0: R_0, 1: R_i, 2: R_g
LOCAL_DIM = 8  # x, y, vx, vy (after the action), ax, ay, ax_prev, ay_prev
N_QUADRATIC = 5  # the first five features are quadratic in u with data-independent Hessians
NONLINEAR_COMPONENTS = (0, 1, 3)  # x, y, vy: the only local entries the neighbour features use


def default_weights() -> dict[str, float]:
    """Documented default feature weights θ (dimensionless; features are standardised)."""
    return {
        "effort": 5.0,
        "speed": 4.0,
        "accel": 1.0,
        "jerk": 0.25,
        "lateral": 1.0,
        "proximity": 6.0,
        "headway": 2.0,
        "lane_change": 1.0,
    }


@dataclass
class RewardDerivatives:
    """Per-feature reward terms of N windows at actions ``u``.

    value : (N, F) feature sums ``Σ_t γ^t w_t φ_f`` (unweighted by θ)
    grad : (N, F, d) gradients w.r.t. u
    hess : (N, F, d, d) Hessians w.r.t. u
    u : (N, d) the actions they were evaluated at
    """

    value: torch.Tensor
    grad: torch.Tensor
    hess: torch.Tensor
    u: torch.Tensor

    def __getitem__(self, idx):
        return RewardDerivatives(self.value[idx], self.grad[idx], self.hess[idx], self.u[idx])

    def groups(self, weights: torch.Tensor):
        """Group sums with feature weights θ (F,): value (N, 3), grad (N, 3, d), hess (N, 3, d, d)."""
        G = _group_matrix(weights)
        return (
            torch.einsum("gf,nf->ng", G, self.value),
            torch.einsum("gf,nfd->ngd", G, self.grad),
            torch.einsum("gf,nfde->ngde", G, self.hess),
        )


def _group_matrix(weights: torch.Tensor) -> torch.Tensor:
    G = weights.new_zeros(3, len(FEATURES))
    for j, name in enumerate(FEATURES):
        G[GROUPS[name], j] = weights[j]
    return G


@dataclass
class RewardModel:
    """The reward family ``R_α = R_0 + cos α R_i + sin α R_g`` with its weights.

    Parameters
    ----------
    weights : dict, optional
        Feature weights θ by name (see :data:`FEATURES`); missing names take
        :func:`default_weights`.
    gamma : float
        Discount γ ∈ (0, 1] per step (default 0.95).
    """

    # Standardisation scales (class attributes with units).
    A0 = 1.0  # [m/s^2] effort scale
    SIGMA_V = 5.0  # [m/s] speed-tracking scale
    SIGMA_A = 2.0  # [m/s^2] longitudinal acceleration comfort
    SIGMA_J = 5.0  # [m/s^3] jerk comfort
    SIGMA_AY = 1.0  # [m/s^2] lateral acceleration comfort
    SIGMA_VY = 2.0  # [m/s] lateral speed near others
    D_X = 6.0  # [m] longitudinal safety margin added to half lengths
    D_Y = 0.8  # [m] lateral safety margin added to half widths
    LANE_SIGMA = 1.5  # [m] lateral width of the same-lane weight
    TAU = 1.5  # [s] desired time headway of followers
    S0 = 2.0  # [m] standstill gap
    L_LC = 15.0  # [m] longitudinal reach of the lane-change consideration

    weights: dict = field(default_factory=default_weights)
    gamma: float = 0.95

    def __post_init__(self):
        unknown = set(self.weights) - set(FEATURES)
        if unknown:
            raise ValueError(f"RewardModel: unknown feature weights {sorted(unknown)}; known: {FEATURES}")
        full = default_weights()
        full.update(self.weights)
        self.weights = full
        if not 0.0 < float(self.gamma) <= 1.0:
            raise ValueError(f"RewardModel: gamma must be in (0, 1], found {self.gamma}")

    # ------------------------------------------------------------------ weights
    def weight_vector(self, dtype=torch.float64) -> torch.Tensor:
        """θ as an (F,) tensor in :data:`FEATURES` order (tensors keep their graph)."""
        vals = [self.weights[n] for n in FEATURES]
        if any(isinstance(v, torch.Tensor) for v in vals):
            return torch.stack([torch.as_tensor(v, dtype=dtype) for v in vals])
        return torch.tensor(vals, dtype=dtype)

    def to_dict(self) -> dict:
        return {
            "weights": {k: float(v) for k, v in self.weights.items()},
            "gamma": float(self.gamma),
            "format": "svo-infer-reward/1",
        }

    @classmethod
    def from_dict(cls, d: dict) -> RewardModel:
        if d.get("format") != "svo-infer-reward/1":
            raise ValueError(f"not an svo-infer reward file (format={d.get('format')!r})")
        return cls(weights=dict(d["weights"]), gamma=float(d["gamma"]))

    def save(self, path) -> None:
        """Write the model as JSON (no pickle)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path) -> RewardModel:
        """Read a reward JSON file (:meth:`save`, ``svo-infer fit-reward``); a file that is not
        one raises ``ValueError`` naming it and what is wrong."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not a JSON file ({exc})") from None
        try:
            if not isinstance(d, dict):
                raise ValueError("expected a JSON object")
            return cls.from_dict(d)
        except (KeyError, TypeError, ValueError) as exc:
            what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"{path}: {what}") from None

    # ------------------------------------------------------------------ structure
    @staticmethod
    def local_map(windows):
        """The affine map ``y_t = c_t + M_t u``: c (N, T, 8), M (T, 8, d)."""
        s0 = windows.states[:, 0]
        T = windows.horizon - 1
        d = 2 * T
        dt = windows.dt
        J = state_jacobian(T, dt, s0.dtype)  # (T, 4, d)
        M = s0.new_zeros(T, LOCAL_DIM, d)
        M[:, :4] = J
        for t in range(T):
            M[t, 4, 2 * t] = M[t, 5, 2 * t + 1] = 1.0
            if t > 0:
                M[t, 6, 2 * t - 2] = M[t, 7, 2 * t - 1] = 1.0
        c = s0.new_zeros(len(windows), T, LOCAL_DIM)
        c[:, :, :4] = free_response(s0, T, dt)
        c[:, 0, 6:] = windows.initial_accel
        return c, M

    def step_features(self, y: torch.Tensor, windows) -> torch.Tensor:
        """Per-step standardised feature values (N, T, F) at local variables ``y`` (N, T, 8)."""
        x, yy, vx, vy, ax, ay, axp, ayp = y.unbind(-1)
        dt = windows.dt
        # (N, T, K, 4): neighbours at the frame reached by each action
        nb = windows.neighbours[:, :, 1:].transpose(1, 2)
        mask = windows.neighbour_mask[:, :, 1:].transpose(1, 2).to(y.dtype)  # (N, T, K)
        Le, We = windows.ego_size[:, 0], windows.ego_size[:, 1]
        Lk, Wk = windows.neighbour_size[..., 0], windows.neighbour_size[..., 1]  # (N, K)
        lx = (0.5 * (Le[:, None] + Lk) + self.D_X)[:, None]  # (N, 1, K)
        ly = (0.5 * (We[:, None] + Wk) + self.D_Y)[:, None]
        dx = x[..., None] - nb[..., 0]  # (N, T, K)
        dy = yy[..., None] - nb[..., 1]

        effort = -(ax**2 + ay**2) / self.A0**2
        speed = -(((vx - windows.desired_speed[:, None]) / self.SIGMA_V) ** 2)
        accel = -((ax / self.SIGMA_A) ** 2)
        jerk = -((ax - axp) ** 2 + (ay - ayp) ** 2) / (dt * self.SIGMA_J) ** 2
        lateral = -((ay / self.SIGMA_AY) ** 2)

        proximity = -(mask * torch.exp(-0.5 * (dx / lx) ** 2 - 0.5 * (dy / ly) ** 2)).sum(-1)
        half_len = (0.5 * (Le[:, None] + Lk))[:, None]
        gap = F.softplus(dx - half_len)
        v_follow = F.softplus(nb[..., 2])
        same_lane = torch.exp(-0.5 * (dy / self.LANE_SIGMA) ** 2)
        behind = torch.sigmoid(dx / 2.0)
        headway = -(mask * same_lane * behind * torch.exp(-gap / (self.TAU * v_follow + self.S0))).sum(-1)
        near = (mask * torch.exp(-0.5 * (dx / self.L_LC) ** 2)).sum(-1)
        lane_change = -((vy / self.SIGMA_VY) ** 2) * near
        return torch.stack([effort, speed, accel, jerk, lateral, proximity, headway, lane_change], -1)

    def step_discount(self, T: int, dtype=torch.float64, step_weights=None) -> torch.Tensor:
        """γ^t w_t, shape (T,) or (N, T) with step weights."""
        gamma = torch.as_tensor(self.gamma, dtype=dtype)
        disc = gamma ** torch.arange(T, dtype=dtype)
        return disc if step_weights is None else disc * step_weights

    def _local_derivatives(self, y: torch.Tensor, windows):
        """Analytic per-step feature values, gradients and Hessians w.r.t. the local variable.

        Returns phi (N, T, F), grad (N, T, F, 8), hess (N, T, F, 8, 8).
        """
        x, yy, vx, vy, ax, ay, axp, ayp = y.unbind(-1)
        N, T = x.shape
        dt = windows.dt
        nb = windows.neighbours[:, :, 1:].transpose(1, 2)
        m = windows.neighbour_mask[:, :, 1:].transpose(1, 2).to(y.dtype)
        Le, We = windows.ego_size[:, 0], windows.ego_size[:, 1]
        Lk, Wk = windows.neighbour_size[..., 0], windows.neighbour_size[..., 1]
        lx = (0.5 * (Le[:, None] + Lk) + self.D_X)[:, None]
        ly = (0.5 * (We[:, None] + Wk) + self.D_Y)[:, None]
        dx = x[..., None] - nb[..., 0]
        dy = yy[..., None] - nb[..., 1]
        nF = len(FEATURES)
        phi = y.new_zeros(N, T, nF)
        g = y.new_zeros(N, T, nF, LOCAL_DIM)
        h = y.new_zeros(N, T, nF, LOCAL_DIM, LOCAL_DIM)
        X, Y, VX, VY, AX, AY, AXP, AYP = range(LOCAL_DIM)

        # effort
        c = 1.0 / self.A0**2
        phi[..., 0] = -c * (ax**2 + ay**2)
        g[..., 0, AX], g[..., 0, AY] = -2 * c * ax, -2 * c * ay
        h[..., 0, AX, AX] = h[..., 0, AY, AY] = -2 * c
        # speed
        c = 1.0 / self.SIGMA_V**2
        r = vx - windows.desired_speed[:, None]
        phi[..., 1] = -c * r**2
        g[..., 1, VX] = -2 * c * r
        h[..., 1, VX, VX] = -2 * c
        # accel
        c = 1.0 / self.SIGMA_A**2
        phi[..., 2] = -c * ax**2
        g[..., 2, AX] = -2 * c * ax
        h[..., 2, AX, AX] = -2 * c
        # jerk
        c = 1.0 / (dt * self.SIGMA_J) ** 2
        jx, jy = ax - axp, ay - ayp
        phi[..., 3] = -c * (jx**2 + jy**2)
        g[..., 3, AX], g[..., 3, AXP] = -2 * c * jx, 2 * c * jx
        g[..., 3, AY], g[..., 3, AYP] = -2 * c * jy, 2 * c * jy
        for a, b in ((AX, AXP), (AY, AYP)):
            h[..., 3, a, a] = h[..., 3, b, b] = -2 * c
            h[..., 3, a, b] = h[..., 3, b, a] = 2 * c
        # lateral
        c = 1.0 / self.SIGMA_AY**2
        phi[..., 4] = -c * ay**2
        g[..., 4, AY] = -2 * c * ay
        h[..., 4, AY, AY] = -2 * c
        # proximity: psi = m exp(-dx^2/2lx^2 - dy^2/2ly^2); phi = -sum psi
        psi = m * torch.exp(-0.5 * (dx / lx) ** 2 - 0.5 * (dy / ly) ** 2)
        phi[..., 5] = -psi.sum(-1)
        g[..., 5, X] = (psi * dx / lx**2).sum(-1)
        g[..., 5, Y] = (psi * dy / ly**2).sum(-1)
        h[..., 5, X, X] = -(psi * (dx**2 / lx**4 - 1 / lx**2)).sum(-1)
        h[..., 5, Y, Y] = -(psi * (dy**2 / ly**4 - 1 / ly**2)).sum(-1)
        h[..., 5, X, Y] = h[..., 5, Y, X] = -(psi * dx * dy / (lx**2 * ly**2)).sum(-1)
        # headway: hk = m A(dy) B(dx); phi = -sum hk
        s2 = self.LANE_SIGMA**2
        A = torch.exp(-0.5 * dy**2 / s2)
        A1 = -A * dy / s2
        A2 = A * (dy**2 / s2**2 - 1 / s2)
        b = torch.sigmoid(dx / 2.0)
        b1 = 0.5 * b * (1 - b)
        b2 = 0.25 * b * (1 - b) * (1 - 2 * b)
        z = dx - (0.5 * (Le[:, None] + Lk))[:, None]
        cst = self.TAU * F.softplus(nb[..., 2]) + self.S0
        sz = torch.sigmoid(z)
        e = torch.exp(-F.softplus(z) / cst)
        e1 = -e * sz / cst
        e2 = e * (sz**2 / cst**2 - sz * (1 - sz) / cst)
        B = b * e
        B1 = b1 * e + b * e1
        B2 = b2 * e + 2 * b1 * e1 + b * e2
        phi[..., 6] = -(m * A * B).sum(-1)
        g[..., 6, X] = -(m * A * B1).sum(-1)
        g[..., 6, Y] = -(m * A1 * B).sum(-1)
        h[..., 6, X, X] = -(m * A * B2).sum(-1)
        h[..., 6, Y, Y] = -(m * A2 * B).sum(-1)
        h[..., 6, X, Y] = h[..., 6, Y, X] = -(m * A1 * B1).sum(-1)
        # lane change: phi = -(vy/s)^2 n(x)
        L2 = self.L_LC**2
        ek = m * torch.exp(-0.5 * dx**2 / L2)
        n0 = ek.sum(-1)
        n1 = -(ek * dx / L2).sum(-1)
        n2 = (ek * (dx**2 / L2**2 - 1 / L2)).sum(-1)
        c = 1.0 / self.SIGMA_VY**2
        phi[..., 7] = -c * vy**2 * n0
        g[..., 7, VY] = -2 * c * vy * n0
        g[..., 7, X] = -c * vy**2 * n1
        h[..., 7, VY, VY] = -2 * c * n0
        h[..., 7, VY, X] = h[..., 7, X, VY] = -2 * c * vy * n1
        h[..., 7, X, X] = -c * vy**2 * n2
        return phi, g, h

    def derivatives(self, windows, u: torch.Tensor | None = None, step_weights=None) -> RewardDerivatives:
        """Value, gradient and Hessian of each feature sum w.r.t. ``u`` (analytic).

        Parameters
        ----------
        windows : Windows (N windows, H frames)
        u : (N, d) actions, default the demonstration ``windows.flat_actions()``.
        step_weights : (N, T) optional per-step weights w_t (temporal attention).
        """
        if u is None:
            u = windows.flat_actions()
        u = u.detach()
        c, M = self.local_map(windows)
        y = c + torch.einsum("tyd,nd->nty", M, u)
        phi, gy, hy = self._local_derivatives(y, windows)
        T = M.shape[0]
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        disc = disc.detach()
        value = torch.einsum("nt,ntf->nf", disc, phi)
        grad = torch.einsum("nt,tyd,ntfy->nfd", disc, M, gy)
        N = len(windows)
        if step_weights is None:
            # The quadratic features' Hessians do not depend on the data: assemble them once.
            q = slice(0, N_QUADRATIC)
            hq = torch.einsum("tyd,tfye->fde", M, torch.matmul(hy[0, :, q] * disc[0, :, None, None, None],
                                                              M[:, None]))
            # the neighbour features only involve x, y and vy of the local variable
            c = torch.tensor(NONLINEAR_COMPONENTS)
            hn = hy[:, :, N_QUADRATIC:][..., c[:, None], c[None, :]] * disc[:, :, None, None, None]
            Mc = M[:, c]
            hnl = torch.einsum("tyd,ntfye->nfde", Mc, torch.matmul(hn, Mc[None, :, None]))
            hessian = torch.cat([hq.expand(N, -1, -1, -1), hnl], 1)
        else:
            hM = torch.matmul(hy * disc[:, :, None, None, None], M[None, :, None])  # (N, T, F, 8, d)
            hessian = torch.einsum("tyd,ntfye->nfde", M, hM)
        return RewardDerivatives(value=value, grad=grad, hess=0.5 * (hessian + hessian.transpose(-1, -2)), u=u)

    def angle_weights(self, alpha: torch.Tensor) -> torch.Tensor:
        """Per-window feature weights (N, F) of ``R_α``: θ_f times 1, cos α or sin α by group."""
        theta = self.weight_vector(alpha.dtype)
        coef = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)
        grp = torch.tensor([GROUPS[f] for f in FEATURES])
        return theta[None, :] * coef[:, grp]

    def combined(self, windows, u: torch.Tensor, feature_weights: torch.Tensor, step_weights=None):
        """Value (N,), gradient (N, d) and Hessian (N, d, d) of ``Σ_f w_nf R_f`` at actions u.

        Same quantities as :meth:`derivatives` contracted with ``feature_weights`` (N, F) (e.g.
        :meth:`angle_weights`), but the features are combined in the 8-dim local space before
        the map to u — several times cheaper when only one combination is needed (Newton steps
        of the optimum-mode Laplace and of the simulator's planner).
        """
        c, M = self.local_map(windows)
        T, Y, d = M.shape
        N = len(windows)
        Mf = M.reshape(T * Y, d)
        y = c + (u @ Mf.T).reshape(N, T, Y)
        phi, gy, hy = self._local_derivatives(y, windows)
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(N, T) if disc.dim() == 1 else disc
        wd = feature_weights[:, None, :] * disc[:, :, None]  # (N, T, F)
        value = (phi * wd).sum((1, 2))
        g = (gy * wd[..., None]).sum(2).reshape(N, T * Y) @ Mf
        hl = (hy * wd[..., None, None]).sum(2)  # (N, T, Y, Y)
        H = Mf.T @ torch.matmul(hl, M[None]).reshape(N, T * Y, d)
        return value, g, 0.5 * (H + H.transpose(-1, -2))

    def values(self, windows, u: torch.Tensor, step_weights=None) -> torch.Tensor:
        """Feature sums (N, F) at actions u (N, d), differentiable w.r.t. u and weights."""
        c, M = self.local_map(windows)
        y = c + torch.einsum("tyd,nd->nty", M, u)
        phi = self.step_features(y, windows)
        T = M.shape[0]
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        return torch.einsum("nt,ntf->nf", disc, phi)

    def reward(self, windows, u: torch.Tensor, alpha: torch.Tensor, step_weights=None) -> torch.Tensor:
        """``R_α(u)`` (N,) for actions u (N, d) and angles alpha (N,)."""
        vals = self.values(windows, u, step_weights)
        G = _group_matrix(self.weight_vector(u.dtype))
        groups = vals @ G.T  # (N, 3)
        return groups[:, 0] + torch.cos(alpha) * groups[:, 1] + torch.sin(alpha) * groups[:, 2]


def trig_combine(groups: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """``g_0 + cos α g_i + sin α g_g`` for groups (N, 3, ...) and alpha (P, N) → (P, N, ...)."""
    extra = groups.dim() - 2
    ca = torch.cos(alpha).reshape(*alpha.shape, *([1] * extra))
    sa = torch.sin(alpha).reshape(*alpha.shape, *([1] * extra))
    return groups[:, 0] + ca * groups[:, 1] + sa * groups[:, 2]


