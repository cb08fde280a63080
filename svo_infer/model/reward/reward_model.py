"""The reward model ``R_α = R_0 + cos α R_i + sin α R_g`` of a feature registry: its weights,
its JSON form, the affine map from actions to local variables, and the analytic derivatives of
the feature sums w.r.t. the actions (per feature, :class:`RewardDerivatives`, or combined with
given weights, :meth:`RewardModel.combined`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from svo_infer.data.dynamics import free_response, state_jacobian
from svo_infer.model.reward.features import (
    LOCAL_DIM,
    Feature,
    FeatureContext,
    LocalVariable,
    _scatter,
)
from svo_infer.model.reward.registry import (
    FEATURE_SETS,
    FEATURE_SPECS,
    PAPER_FEATURES,
    RESPONSE_FEATURES,
    check_features,
    default_weights,
    feature_groups,
    feature_names,
    feature_set_name,
)

__all__ = ["RewardDerivatives", "RewardModel", "group_matrix", "trig_combine"]


class _FeatureScale:
    """Read-only alias on :class:`RewardModel` of a feature's scale (e.g. ``SIGMA_V``)."""

    def __init__(self, feature: str, attr: str):
        self.feature, self.attr = feature, attr

    def __get__(self, obj, owner=None):
        features = FEATURE_SPECS if obj is None else obj.features
        for f in features:
            if f.name == self.feature:
                return getattr(f, self.attr)
        raise AttributeError(f"{self.attr}: the model has no feature {self.feature!r}")

    def __set__(self, obj, value):
        raise AttributeError(
            f"{self.attr} is a scale of the {self.feature!r} feature: set it on that Feature"
        )


# ---------------------------------------------------------------------------- derivatives
@dataclass
class RewardDerivatives:
    """Per-feature reward terms of N windows at actions ``u``.

    value : (N, F) feature sums ``Σ_t γ^t w_t φ_f`` (unweighted by θ)
    grad : (N, F, d) gradients w.r.t. u
    hess : (N, F, d, d) Hessians w.r.t. u
    u : (N, d) the actions they were evaluated at
    features : the feature registry of the F axis (default :data:`FEATURE_SPECS`)
    """

    value: torch.Tensor
    grad: torch.Tensor
    hess: torch.Tensor
    u: torch.Tensor
    features: tuple = field(default=FEATURE_SPECS, repr=False)

    def __getitem__(self, idx):
        return RewardDerivatives(
            self.value[idx], self.grad[idx], self.hess[idx], self.u[idx], self.features
        )

    def groups(self, weights: torch.Tensor):
        """Group sums with feature weights θ (F,): value (N, 3), grad (N, 3, d), hess (N, 3, d, d)."""
        G = group_matrix(weights, self.features)
        return (
            torch.einsum("gf,nf->ng", G, self.value),
            torch.einsum("gf,nfd->ngd", G, self.grad),
            torch.einsum("gf,nfde->ngde", G, self.hess),
        )


def group_matrix(
    weights: torch.Tensor, features: Sequence[Feature] = FEATURE_SPECS
) -> torch.Tensor:
    """The (3, F) matrix ``G`` with ``G[group(f), f] = θ_f``: feature sums (.., F) → group sums.

    Parameters
    ----------
    weights : (F,) feature weights θ in the order of ``features``.
    features : the feature registry (default :data:`FEATURE_SPECS`).
    """
    G = weights.new_zeros(3, len(features))
    for j, f in enumerate(features):
        G[f.group, j] = weights[j]
    return G


# ---------------------------------------------------------------------------- the model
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
    features : sequence of Feature, optional
        The feature registry (default :data:`FEATURE_SPECS`, the paper's); the F axis of
        every output follows its order. :data:`RESPONSE_FEATURES` (or :meth:`response`) gives
        the response reward. :meth:`save` records the set's name (``"paper"``,
        ``"response"``, or ``"custom"``) and its feature names; :meth:`load` rebuilds a named
        set, a custom one is read back with ``RewardModel.from_dict(d, features=...)``.
    """

    # Read-only aliases of the features' standardisation scales (defined, with units, on the
    # Feature classes: Effort.A0 [m/s^2], Speed.SIGMA_V [m/s], ...).
    A0 = _FeatureScale("effort", "A0")
    SIGMA_V = _FeatureScale("speed", "SIGMA_V")
    SIGMA_A = _FeatureScale("accel", "SIGMA_A")
    SIGMA_J = _FeatureScale("jerk", "SIGMA_J")
    SIGMA_AY = _FeatureScale("lateral", "SIGMA_AY")
    SIGMA_VY = _FeatureScale("lane_change", "SIGMA_VY")
    D_X = _FeatureScale("proximity", "D_X")
    D_Y = _FeatureScale("proximity", "D_Y")
    LANE_SIGMA = _FeatureScale("headway", "LANE_SIGMA")
    TAU = _FeatureScale("headway", "TAU")
    S0 = _FeatureScale("headway", "S0")
    L_LC = _FeatureScale("lane_change", "L_LC")

    weights: dict = field(default_factory=dict)
    gamma: float = 0.95
    features: tuple = field(default=FEATURE_SPECS, repr=False)

    def __post_init__(self):
        self.features = check_features(self.features)
        names = self.feature_names
        unknown = set(self.weights) - set(names)
        if unknown:
            raise ValueError(
                f"RewardModel: unknown feature weights {sorted(unknown)}; known: {names}"
            )
        full = default_weights(self.features)
        full.update(self.weights)
        self.weights = full
        if not 0.0 < float(self.gamma) <= 1.0:
            raise ValueError(f"RewardModel: gamma must be in (0, 1], found {self.gamma}")

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The names of the model's features (the F axis), e.g. :data:`FEATURES`."""
        return feature_names(self.features)

    @property
    def feature_groups(self) -> dict[str, int]:
        """``{name: group}`` of the model's features (0: R_0, 1: R_i, 2: R_g)."""
        return feature_groups(self.features)

    # ------------------------------------------------------------------ weights
    def weight_vector(self, dtype=torch.float64) -> torch.Tensor:
        """θ as an (F,) tensor in feature order (tensors keep their graph)."""
        vals = [self.weights[n] for n in self.feature_names]
        if any(isinstance(v, torch.Tensor) for v in vals):
            return torch.stack([torch.as_tensor(v, dtype=dtype) for v in vals])
        return torch.tensor(vals, dtype=dtype)

    @classmethod
    def paper(cls, **kw) -> RewardModel:
        """The paper's reward (:data:`PAPER_FEATURES`, the default); ``kw`` as for the class."""
        return cls(features=PAPER_FEATURES, **kw)

    @classmethod
    def response(cls, **kw) -> RewardModel:
        """The response reward (:data:`RESPONSE_FEATURES`): R_g is the followers' IDM braking
        and the braking a merger's cut-in would cost the ego (the merger's gap).

        ``kw`` (``weights``, ``gamma``) as for the class; see :class:`FollowerBraking`,
        :class:`MergerGap`, :class:`GapAhead` and :class:`Clearance`.
        """
        return cls(features=RESPONSE_FEATURES, **kw)

    @property
    def feature_set(self) -> str:
        """The name of the model's feature set in :data:`FEATURE_SETS`, or ``"custom"``."""
        return feature_set_name(self.features) or "custom"

    def to_dict(self) -> dict:
        """JSON-serialisable description: weights, γ, the feature set's name and feature names."""
        return {
            "weights": {k: float(v) for k, v in self.weights.items()},
            "gamma": float(self.gamma),
            "features": self.feature_set,
            "feature_names": list(self.feature_names),
            "format": "svo-infer-reward/1",
        }

    @classmethod
    def from_dict(cls, d: dict, features: Sequence[Feature] | None = None) -> RewardModel:
        """The model of :meth:`to_dict`'s output ``d``.

        Parameters
        ----------
        d : dict
            ``weights``, ``gamma``, ``format`` and, since the response reward, ``features``
            (a name in :data:`FEATURE_SETS` or ``"custom"``) and ``feature_names``; a dict
            without ``features`` (older files) is the paper set. A ``"response"`` file written
            before the merger gap (its feature names, or without them its weights, those of
            ``"response-v1"``) is the ``"response-v1"`` set.
        features : sequence of Feature, optional
            The registry to rebuild with; needed only for a ``"custom"`` set. Where ``d``
            records feature names, they must be those of this registry.
        """
        if d.get("format") != "svo-infer-reward/1":
            raise ValueError(f"not an svo-infer reward file (format={d.get('format')!r})")
        recorded = d.get("feature_names")
        if features is None:
            key = d.get("features", "paper")
            if key not in FEATURE_SETS:
                raise ValueError(
                    f"unknown feature set {key!r} (named sets: {sorted(FEATURE_SETS)}); "
                    f"pass the registry as features= (feature names {recorded})"
                )
            features = FEATURE_SETS[_legacy_set(key, recorded, d.get("weights", {}))]
        features = tuple(features)
        if recorded is not None and list(recorded) != list(feature_names(features)):
            raise ValueError(
                f"the file records features {list(recorded)}, the registry has "
                f"{list(feature_names(features))}"
            )
        return cls(weights=dict(d["weights"]), gamma=float(d["gamma"]), features=features)

    def save(self, path) -> None:
        """Write the model as JSON (no pickle)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path) -> RewardModel:
        """Read a reward JSON file (:meth:`save`, ``svo-infer fit-reward``); a file that is not
        one raises ``ValueError`` naming it and what is wrong. The feature set is the one the
        file names (``"features"``; files without the key are the paper set)."""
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

    def context(self, windows, dtype=torch.float64) -> FeatureContext:
        """The :class:`FeatureContext` of ``windows`` (built once per evaluation)."""
        return FeatureContext.from_windows(windows, dtype)

    def step_features(self, y: torch.Tensor, windows) -> torch.Tensor:
        """Per-step standardised feature values (N, T, F) at local variables ``y`` (N, T, 8).

        The value-only path of :meth:`Feature.evaluate` (differentiable by autograd w.r.t. y).
        """
        ctx = self.context(windows, y.dtype)
        v = LocalVariable(*y.unbind(-1))
        return torch.stack([f.evaluate(v, ctx, derivatives=False)[0] for f in self.features], -1)

    def step_discount(self, T: int, dtype=torch.float64, step_weights=None) -> torch.Tensor:
        """γ^t w_t, shape (T,) or (N, T) with step weights."""
        gamma = torch.as_tensor(self.gamma, dtype=dtype)
        disc = gamma ** torch.arange(T, dtype=dtype)
        return disc if step_weights is None else disc * step_weights

    def local_derivatives(self, y: torch.Tensor, windows):
        """Analytic per-step feature values, gradients and Hessians w.r.t. the local variable.

        Parameters
        ----------
        y : (N, T, 8) local variables ``y_t`` (see :class:`LocalVariable`).
        windows : Windows (N windows, T + 1 frames).

        Returns
        -------
        phi : (N, T, F) values; grad : (N, T, F, 8); hess : (N, T, F, 8, 8) (symmetric).
        """
        N, T = y.shape[:2]
        ctx = self.context(windows, y.dtype)
        v = LocalVariable(*y.unbind(-1))
        nF = len(self.features)
        phi = y.new_zeros(N, T, nF)
        g = y.new_zeros(N, T, nF, LOCAL_DIM)
        h = y.new_zeros(N, T, nF, LOCAL_DIM, LOCAL_DIM)
        for j, f in enumerate(self.features):
            value, grad, hess = f.evaluate(v, ctx)
            phi[..., j] = value
            _scatter(g[..., j, :], h[..., j, :, :], grad, hess)
        return phi, g, h

    def derivatives(
        self, windows, u: torch.Tensor | None = None, step_weights=None
    ) -> RewardDerivatives:
        """Value, gradient and Hessian of each feature sum w.r.t. ``u`` (analytic).

        Parameters
        ----------
        windows : Windows (N windows, H frames)
        u : (N, d) actions, default the demonstration ``windows.flat_actions()``.
        step_weights : (N, T) optional per-step weights w_t (temporal attention).

        Returns
        -------
        RewardDerivatives with value (N, F), grad (N, F, d), hess (N, F, d, d).
        """
        if u is None:
            u = windows.flat_actions()
        u = u.detach()
        c, M = self.local_map(windows)
        y = c + torch.einsum("tyd,nd->nty", M, u)
        phi, gy, hy = self.local_derivatives(y, windows)
        T = M.shape[0]
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        disc = disc.detach()
        value = torch.einsum("nt,ntf->nf", disc, phi)
        grad = torch.einsum("nt,tyd,ntfy->nfd", disc, M, gy)
        N = len(windows)
        if step_weights is None:
            quad = [j for j, f in enumerate(self.features) if f.quadratic]
            nonlin = [j for j, f in enumerate(self.features) if not f.quadratic]
            d = M.shape[-1]
            hessian = u.new_empty(N, len(self.features), d, d)
            if quad:
                # Quadratic features' Hessians do not depend on the data: map (and symmetrise) them once.
                hq = hy[0, :, quad] * disc[0, :, None, None, None]  # (T, Fq, 8, 8)
                hq = torch.einsum("tyd,tfye->fde", M, torch.matmul(hq, M[:, None]))
                hessian[:, quad] = 0.5 * (hq + hq.transpose(-1, -2))
            if nonlin:
                # the other features only involve the local components they declare
                comps = sorted(set().union(*(self.features[j].components for j in nonlin)))
                cidx = torch.tensor(comps)
                hn = (
                    hy[:, :, nonlin][..., cidx[:, None], cidx[None, :]]
                    * disc[:, :, None, None, None]
                )
                Mc = M[:, cidx]
                hn = torch.einsum("tyd,ntfye->nfde", Mc, torch.matmul(hn, Mc[None, :, None]))
                hessian[:, nonlin] = 0.5 * (hn + hn.transpose(-1, -2))
        else:
            hM = torch.matmul(
                hy * disc[:, :, None, None, None], M[None, :, None]
            )  # (N, T, F, 8, d)
            hessian = torch.einsum("tyd,ntfye->nfde", M, hM)
            hessian = 0.5 * (hessian + hessian.transpose(-1, -2))
        return RewardDerivatives(
            value=value,
            grad=grad,
            hess=hessian,  # symmetric
            u=u,
            features=self.features,
        )

    def angle_weights(self, alpha: torch.Tensor) -> torch.Tensor:
        """Per-window feature weights (N, F) of ``R_α``: θ_f times 1, cos α or sin α by group."""
        theta = self.weight_vector(alpha.dtype)
        coef = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)
        grp = torch.tensor([f.group for f in self.features])
        return theta[None, :] * coef[:, grp]

    def combined(self, windows, u: torch.Tensor, feature_weights: torch.Tensor, step_weights=None,
                 features=None, derivatives: bool = True):
        """Value (N,), gradient (N, d) and Hessian (N, d, d) of ``Σ_f w_nf R_f`` at actions u.

        Same quantities as :meth:`derivatives` contracted with ``feature_weights`` (N, F) (e.g.
        :meth:`angle_weights`), but the features are combined in the local space before the map
        to u, and no per-feature gradient or Hessian is ever formed: each feature's sparse
        local entries are added, weighted, into one (N, T, C, C) local Hessian over only the C
        local components the selected features use — several times cheaper when only one
        combination is needed (Newton steps of the optimum-mode Laplace and of the
        simulator's planner).

        Parameters
        ----------
        windows : Windows (N windows).
        u : (N, d) actions [m/s²].
        feature_weights : (N, F) weights of every feature of the registry.
        step_weights : (N, T) optional per-step weights w_t.
        features : sequence of int, optional — indices of the features to include (default
            all); the others are left out of the sum.
        derivatives : bool — False returns (value, None, None).
        """
        c, M = self.local_map(windows)
        T = M.shape[0]
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        return self.combined_at(self.context(windows, u.dtype), c, M, u, feature_weights, disc,
                                features=features, derivatives=derivatives)

    def combined_at(self, ctx: FeatureContext, c: torch.Tensor, M: torch.Tensor, u: torch.Tensor,
                    feature_weights: torch.Tensor, disc: torch.Tensor, features=None,
                    derivatives: bool = True):
        """:meth:`combined` on a prebuilt context: ``ctx`` (B rows), ``c`` (B, T, 8) and ``M``
        (T, 8, d) of :meth:`local_map`, ``disc`` (B, T) the step discounts γ^t w_t, ``u`` (B, d),
        ``feature_weights`` (B, F). Used by the optimum expansion's Newton solve, which evaluates
        many (α, window) elements on contexts gathered once per block."""
        B, T = c.shape[:2]
        d = M.shape[-1]
        sel = range(len(self.features)) if features is None else list(features)
        v = LocalVariable(*(c + (u @ M.reshape(T * LOCAL_DIM, d).T).reshape(B, T, LOCAL_DIM)).unbind(-1))
        value = u.new_zeros(B)
        if not derivatives:
            for j in sel:
                phi = self.features[j].evaluate(v, ctx, derivatives=False)[0]
                value = value + (phi * disc * feature_weights[:, j, None]).sum(-1)
            return value, None, None
        grads: dict = {}
        hess: dict = {}
        for j in sel:
            phi, gr, he = self.features[j].evaluate(v, ctx)
            wd = disc * feature_weights[:, j, None]  # (B, T)
            value = value + (phi * wd).sum(-1)
            for a, val in gr.items():
                grads[a] = grads[a] + wd * val if a in grads else wd * val
            for ab, val in he.items():
                ab = (min(ab), max(ab))
                hess[ab] = hess[ab] + wd * val if ab in hess else wd * val
        if not grads and not hess:
            return value, u.new_zeros(B, d), u.new_zeros(B, d, d)
        comps = sorted(grads)
        G = torch.stack([grads[a].expand(B, T) for a in comps], -1)  # (B, T, C)
        g = G.reshape(B, -1) @ M[:, comps].reshape(-1, d)
        # H = Σ_t Σ_(a≤b) h_t,ab (m_ta m_tbᵀ + m_tb m_taᵀ [a≠b]): matrix products over the whole
        # block, one per set of pairs that touch the same entries of H (in the road frame x, vx
        # move only with ax and y, vy only with ay, so most products would multiply zeros)
        H = u.new_zeros(B, d * d)
        for pairs, cols, K in _hessian_map(M, tuple(sorted(hess))):
            Hp = torch.stack([hess[ab].expand(B, T) for ab in pairs], -1).reshape(B, -1)  # (B, T·pairs)
            if cols is None:
                H += Hp @ K
            else:
                H.index_add_(1, cols, Hp @ K)  # (no gather of H[:, cols] first)
        return value, g, H.reshape(B, d, d)

    def values(self, windows, u: torch.Tensor, step_weights=None) -> torch.Tensor:
        """Feature sums (N, F) at actions u (N, d), differentiable w.r.t. u and weights."""
        c, M = self.local_map(windows)
        y = c + torch.einsum("tyd,nd->nty", M, u)
        phi = self.step_features(y, windows)
        T = M.shape[0]
        disc = self.step_discount(T, u.dtype, step_weights)
        disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        return torch.einsum("nt,ntf->nf", disc, phi)

    def reward(
        self, windows, u: torch.Tensor, alpha: torch.Tensor, step_weights=None
    ) -> torch.Tensor:
        """``R_α(u)`` (N,) for actions u (N, d) and angles alpha (N,)."""
        vals = self.values(windows, u, step_weights)
        G = group_matrix(self.weight_vector(u.dtype), self.features)
        groups = vals @ G.T  # (N, 3)
        return groups[:, 0] + torch.cos(alpha) * groups[:, 1] + torch.sin(alpha) * groups[:, 2]


def _hessian_map(M: torch.Tensor, pairs: tuple):
    """The linear map from the local Hessian entries of ``pairs`` [(a, b), a ≤ b] at every step to
    the Hessian in u (flattened, d²), split into groups of pairs with the same nonzero columns.

    Returns [(pairs of the group, columns (None: all) , K (T·|group|, |columns|))], K rows ordered
    (t, pair) to match a (B, T, |group|) table of entries."""
    T, _, d = M.shape
    maps = []
    for a, b in pairs:
        K = M[:, a, :, None] * M[:, b, None, :]
        if a != b:
            K = K + M[:, b, :, None] * M[:, a, None, :]
        maps.append(K.reshape(T, d * d))
    groups: dict = {}
    for p, K in zip(pairs, maps, strict=True):
        key = tuple(torch.nonzero((K != 0).any(0))[:, 0].tolist())
        groups.setdefault(key, []).append((p, K))
    out = []
    for key, members in groups.items():
        cols = torch.tensor(key, dtype=torch.long)
        K = torch.stack([k for _, k in members], 1)  # (T, |group|, d²)
        full = len(key) == d * d
        K = K.reshape(T * len(members), d * d)
        out.append(([p for p, _ in members], None if full else cols, K if full else K[:, cols].contiguous()))
    return out


def trig_combine(groups: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """``g_0 + cos α g_i + sin α g_g`` for groups (N, 3, ...) and alpha (P, N) → (P, N, ...)."""
    extra = groups.dim() - 2
    ca = torch.cos(alpha).reshape(*alpha.shape, *([1] * extra))
    sa = torch.sin(alpha).reshape(*alpha.shape, *([1] * extra))
    return groups[:, 0] + ca * groups[:, 1] + sa * groups[:, 2]


#: Named sets a saved name may stand for, newest first: a file written before a set gained a
#: feature records the old feature names under the same name.
_LEGACY_SETS = {"response": ("response", "response-v1")}


def _legacy_set(key: str, recorded, weights) -> str:
    """The name in :data:`FEATURE_SETS` of a file's set ``key``: the first of its versions whose
    feature names equal the recorded ones (without recorded names: the weights' keys), else
    ``key`` (the names are then checked and reported against it)."""
    names = list(recorded) if recorded is not None else sorted(weights)
    for cand in _LEGACY_SETS.get(key, (key,)):
        have = list(feature_names(FEATURE_SETS[cand]))
        if names == (have if recorded is not None else sorted(have)):
            return cand
    return key

