"""LaplaceLikelihood: the likelihood that computes, from a set of windows under a reward model."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch

from svo_infer.model.constraints import ConstraintRule
from svo_infer.model.likelihood.base import LikelihoodParts, WindowLikelihood
from svo_infer.model.likelihood.constants import (
    _CLIP_DEPTH,
    _CLIP_SOFT,
    _LOG2PI,
    _MARGIN,
    _NODE_CHUNK,
    _SUPPORT_BISECT,
    _SUPPORT_BISECT_OPTIMUM,
    _SUPPORT_SCAN,
    _SUPPORT_SCAN_OPTIMUM,
    ACTION_SETS,
    DEFAULT_DEGREE,
    INTERP_TOL,
    MAX_DEGREE,
    REG_FLOOR,
)
from svo_infer.model.likelihood.interpolant import ChebyshevLogLik, _pad
from svo_infer.model.likelihood.laplace import demo_parts_at_nodes, select_actions
from svo_infer.model.likelihood.linalg import (
    _chol_solve,
    _demo_at_nodes,
    _floored_inverse,
    _floored_step,
    _quad_logdet,
    _restricted_quad_logdet,
    _weyl_lower_bound,
    eigenvalue_floor,
)
from svo_infer.model.likelihood.newton import _OPT_BLOCK, _OptimumSolver
from svo_infer.model.likelihood.nuisance import (
    NuisanceParts,
    NuisancePrior,
    fit_stats,
    integrate_stats,
    nuisance_terms,
)
from svo_infer.model.likelihood.spec import (
    ActionSet,
    IndefiniteRule,
    LaplaceMode,
    LikelihoodSpec,
    RationalityPrior,
    Scoring,
)
from svo_infer.model.likelihood.support import _restricted_rows, _support_table, scan_support
from svo_infer.model.reward import RewardDerivatives, RewardModel, trig_combine


class LaplaceLikelihood(WindowLikelihood):
    """``log P(u_n | α)`` for N windows under a reward model (Laplace-approximated log Z).

    Usually built by :meth:`LikelihoodSpec.build`. The keyword defaults are those of
    ``LikelihoodSpec()``, the default model: the response reward, the optimum expansion, β
    inferred under :class:`RationalityPrior` Gamma(2, 2), first-action scoring with
    constrained actions censored (``censor="auto"``), ``indefinite="restrict"``; so
    ``LaplaceLikelihood(windows)`` equals ``LikelihoodSpec().build(windows)``. The paper's model
    is ``LikelihoodSpec.paper().build(windows)``.

    Parameters
    ----------
    windows : Windows
    reward : RewardModel, optional (default :meth:`RewardModel.response`)
    laplace : "optimum" | "demo"
    low, high : float, support of α [rad] for the interpolant
    degree : int, Chebyshev degree of the interpolants (:data:`DEFAULT_DEGREE`)
    step_weights : (N, T) optional per-step weights
    derivatives : RewardDerivatives, optional, precomputed at the demonstration
    newton_steps : int, Newton iterations of the optimum expansion
    actions : "both" | "longitudinal" | "lateral", the scored action entries (one axis: its
        conditional law given the other; at the optimum, the conditional optimum)
    rationality : RationalityPrior or None; β integrated out (None: β = 1)
    scoring : "first-action" | "window" (see :class:`LikelihoodSpec`)
    censor : ConstraintRule, None or "auto" (see :class:`LikelihoodSpec`); ``censored`` (N,) bool
        and ``censor_reasons`` hold what it found
    nuisance : NuisancePrior, None or "auto" (see :class:`LikelihoodSpec`): the driver's desired
        speed and taste for progress integrated out (:mod:`svo_infer.model.likelihood.nuisance`)
    indefinite : "restrict" | "floor" (see :class:`LikelihoodSpec`). With ``"restrict"``,
        ``regularised`` lists the windows with α where −H(α) is not positive definite: their
        interpolants are fitted to the eigenvalue-floored values (a smooth extension across the
        excluded α) and masked outside the support, found on a 257-point scan of [low, high]
        with each boundary bisected to ~1e-12 rad (65 points and ~4e-9 rad at the optimum;
        :meth:`support_intervals`).
    """

    def __init__(self, windows, reward: RewardModel | None = None, laplace: LaplaceMode = "optimum",
                 low: float = -math.pi / 2, high: float = math.pi, degree: int = DEFAULT_DEGREE,
                 step_weights=None, derivatives: RewardDerivatives | None = None,
                 newton_steps: int = 20, actions: ActionSet = "both",
                 rationality: RationalityPrior | None = RationalityPrior(), scoring: Scoring = "first-action",
                 censor: ConstraintRule | Literal["auto"] | None = "auto", indefinite: IndefiniteRule = "restrict",
                 nuisance: NuisancePrior | Literal["auto"] | None = "auto"):
        spec = LikelihoodSpec(reward=reward, laplace=laplace, actions=actions, degree=degree,
                              newton_steps=newton_steps, rationality=rationality,
                              scoring=scoring, censor=censor, indefinite=indefinite,
                              nuisance=nuisance)  # validates the options
        if not high > low:
            raise ValueError(f"support must have low < high, found [{low}, {high}]")
        self.spec = spec
        self.windows = windows
        self.reward = spec.reward
        self.laplace = laplace
        self.rationality = spec.rationality
        self.scoring = scoring
        self.indefinite = indefinite
        self.censor = spec.censor  # "auto" resolved by the spec
        self.nuisance = spec.nuisance
        self.low, self.high, self.degree = float(low), float(high), int(degree)
        self.step_weights = step_weights
        self.newton_steps = int(newton_steps)
        self.actions = actions
        self.derivs = derivatives or self.reward.derivatives(windows, step_weights=step_weights)
        self.theta = self.reward.weight_vector()
        self.groups = select_actions(self.derivs.groups(self.theta), actions)
        full_d = self.derivs.grad.shape[-1]
        sel = ACTION_SETS[actions]
        self._entries = torch.arange(full_d) if sel is None else torch.arange(sel, full_d, 2)
        self._parts: LikelihoodParts | None = None
        self._interp = None
        self.regularised = torch.zeros(len(windows), dtype=torch.bool)
        self.newton_failures = 0
        self.censor_reasons = {} if self.censor is None else self.censor.flags(windows)
        self.censored = self.censor_reasons.get("censored", torch.zeros(len(windows), dtype=torch.bool))

    def __len__(self) -> int:
        return len(self.windows)

    @property
    def d(self) -> int:
        """Number of action entries a window's plan has in the scored set (28 for both, 14 for
        one axis)."""
        return self.groups[1].shape[-1]

    @property
    def dof(self) -> int:
        """Scored entries per window: ``d`` (window scoring) or the first action's (2 or 1)."""
        if self.scoring == "window":
            return self.d
        return 2 if self.actions == "both" else 1

    # ----------------------------------------------------------------- nuisance
    @property
    def n_stats(self) -> int:
        """Packed nuisance statistics per element (0 without nuisance)."""
        if self.nuisance is None:
            return 0
        m = len(self.nuisance.names)
        return m * (m + 1) // 2 + m

    def _speed_terms(self):
        """Per window: ∂∇φ_s/∂v_des (N, d) (constant: φ_s is quadratic in vx, linear in u) and the
        speed feature's gradient (N, d) and Hessian (N, d, d) at the demonstration, unweighted."""
        if getattr(self, "_speed", None) is None:
            names = self.reward.feature_names
            j = names.index("speed")
            feat = self.reward.features[j]
            _, M = self.reward.local_map(self.windows)
            T = M.shape[0]
            disc = self.reward.step_discount(T, torch.float64, self.step_weights)
            disc = disc.expand(len(self.windows), T) if disc.dim() == 1 else disc
            c = 1.0 / feat.SIGMA_V**2
            dv = 2 * c * torch.einsum("nt,td->nd", disc, M[:, 2])  # VX is local component 2
            self._speed = (dv, self.derivs.grad[:, j], self.derivs.hess[:, j], float(self.theta[j]))
        return self._speed

    def _nuisance_G(self, alpha: torch.Tensor, n: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """∂g/∂ν (B, k, m) on the scored entries for elements (window n (B,), angle alpha (B,),
        expansion point u (B, d))."""
        dv, grad, hess, th = self._speed_terms()
        cols = []
        for name in self.nuisance.names:
            if name == "desired_speed":
                cols.append(dv[n])
            else:  # progress: ∇φ_s at u (quadratic feature: exact from the demonstration's terms)
                du = u - self.derivs.u[n]
                cols.append(grad[n] + (hess[n] @ du[..., None])[..., 0])
        G = torch.stack(cols, -1)[:, self._entries]  # (B, k, m)
        return (th * torch.cos(alpha))[:, None, None] * G

    def _first(self):
        return self.dof if self.scoring == "first-action" else None

    def _demo_stats(self, alpha: torch.Tensor) -> torch.Tensor:
        """Nuisance statistics (P, N, E) at the demonstration expansion, at alpha (P, N)."""
        P, N = alpha.shape
        _, grad, hess = self.groups
        out = torch.empty(P, N, self.n_stats, dtype=torch.float64)
        for j in range(0, N, _NODE_CHUNK):
            sl = slice(j, j + _NODE_CHUNK)
            a = alpha[:, sl]
            g = trig_combine(grad[sl], a)  # (P, n, k)
            A = -trig_combine(hess[sl], a)
            B = a.numel()
            A, g = A.reshape(B, *A.shape[-2:]), g.reshape(B, -1)
            L, info = torch.linalg.cholesky_ex(A)
            L = torch.where((info != 0)[:, None, None], torch.eye(A.shape[-1], dtype=A.dtype), L)
            resid = -torch.cholesky_solve(g[..., None], L)[..., 0]
            n = torch.arange(N)[sl].repeat(P)
            G = self._nuisance_G(a.reshape(-1), n, self.derivs.u[n])
            out[:, sl] = nuisance_terms(A, G, resid, self._first()).reshape(P, -1, self.n_stats)
        return out

    def _offset(self) -> torch.Tensor:
        """(N, m) each nuisance parameter's value at ν = 0 (the assumed desired speed [m/s]; κ = 1)."""
        cols = [self.windows.desired_speed.to(torch.float64) if nm == "desired_speed"
                else torch.ones(len(self.windows), dtype=torch.float64) for nm in self.nuisance.names]
        return torch.stack(cols, -1)

    def _integrated(self, q, ld, stats):
        """Q', L' from node values q, ld (P, n) and statistics (P, n, E)."""
        return integrate_stats(q, ld, stats, self.nuisance.variances)

    def _fit_error(self, fq, fl, q, ld, st=None, fs=None) -> torch.Tensor:
        """(n,) estimated interpolation error [nats] of the fits fq, fl of node values q, ld (P, n);
        with nuisance statistics st (P, n, E) and their fits fs, plus the fits' errors carried into
        Q' + ½L' (each statistic moved by its own estimated error, all up and all down, at every node)."""
        err = fq.error + 0.5 * fl.error
        if st is None:
            return err
        es = torch.stack([f.error for f in fs], -1)  # (n, E)
        q0, l0 = self._integrated(q, ld, st)
        base = q0 + 0.5 * l0
        moved = []
        for sign in (1.0, -1.0):
            q1, l1 = self._integrated(q, ld, st + sign * es)
            moved.append(((q1 + 0.5 * l1) - base).abs().amax(0))
        return err + torch.maximum(*moved)

    def _baked(self, q, ld, st, cols):
        """Restricted windows integrate their nuisance per window: Q', L' of columns ``cols`` of the
        node values (q, ld (P, n): those columns; st (P, N', E): all), and st with those columns
        zeroed (they then add nothing along a track). Without nuisance, unchanged."""
        if st is None:
            return q, ld, st
        q, ld = self._integrated(q, ld, st[:, cols])
        st = st.clone()
        st[:, cols] = 0.0
        return q, ld, st

    # ----------------------------------------------------------------- direct
    def direct_parts(self, alpha: torch.Tensor, nuisance: bool = False):
        """Q(α), L(α) (P, N) evaluated directly (no interpolation) at alpha (P, N) [rad] (the
        values the interpolants of ``parts().data``, ``parts().logdet`` fit: floored on
        ``regularised`` windows; unmasked); ``nuisance=True``: Q'(α), L'(α), the nuisance
        integrated (as :meth:`log_prob` uses them)."""
        q, ld, _, stats = self._eval(alpha, self.regularised)
        if nuisance and stats is not None:
            q, ld = self._integrated(q, ld, stats)
        return q, ld

    def _eval(self, alpha: torch.Tensor, floor: torch.Tensor | None = None):
        """Q, L and pd (P, N) at alpha (P, N) and the nuisance statistics (P, N, E) or None: pd is
        True where −H(α) at the expansion point is positive definite (and, at the optimum, Newton
        converged). ``floor`` (N,) bool: windows
        evaluated with the eigenvalue floor at every α. With ``indefinite="floor"`` the previous
        rule applies (the floor also on elements that are not positive definite with margin)."""
        old = self.indefinite == "floor"
        if self.laplace == "optimum":
            return self._optimum_parts(alpha, floor)
        stats = self._demo_stats(alpha) if self.nuisance is not None else None
        _, grad, hess = self.groups
        g = trig_combine(grad, alpha)
        A = -trig_combine(hess, alpha)
        if self.scoring == "window":
            if old:
                quad, logdet, ok = _quad_logdet(A, g, None if floor is None else floor.expand(alpha.shape))
                return -0.5 * quad, logdet, ok, stats
            quad, logdet, pd = _restricted_quad_logdet(A, g, floor)
            return -0.5 * quad, logdet, pd, stats
        # the plan's Gaussian at the demonstration: mean u + A⁻¹g, covariance A⁻¹
        if old:
            q, ld = self._first_action_parts(A, -torch.linalg.solve(A, g[..., None])[..., 0])
            return q, ld, torch.ones_like(q, dtype=torch.bool), stats
        return (*self._first_action_restricted(A, g, None, floor), stats)

    def _first_action_parts(self, A: torch.Tensor, resid: torch.Tensor):
        """Q, L of the first action's marginal: resid (…, d) = observed − plan mean, A (…, d, d)
        the plan's precision (−H) on the scored entries."""
        k = self.dof
        S = _floored_inverse(A)[..., :k, :k]
        r = resid[..., :k]
        L = torch.linalg.cholesky(S)
        z = torch.linalg.solve_triangular(L, r[..., None], upper=False)[..., 0]
        return -0.5 * z.pow(2).sum(-1), -2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)

    def _first_action_restricted(self, A, g, resid, floor, chol=None, whitened=False):
        """First-action parts with ``indefinite="restrict"``: Cholesky where −H is positive
        definite (exact; the marginal covariance from the factor), the floor elsewhere and on
        ``floor`` windows. ``g`` (…, d): the plan's mean is u + A⁻¹g (demo); or ``resid`` given;
        ``chol``: optional ``(L, ok)``, A's Cholesky factor and where it succeeded, if known;
        ``whitened``: return the whitened residual ``z`` (…, k) (``Q = −½|z|²``) and pd instead."""
        k = self.dof
        if chol is None:
            L, info = torch.linalg.cholesky_ex(A)
            pd = info == 0
        else:
            L, pd = chol
        use = pd if floor is None else pd & ~floor.expand(pd.shape)
        if resid is None:
            resid = torch.zeros_like(g)
            resid[use] = -_chol_solve(L[use], g[use])
            if (~use).any():
                resid[~use] = -_floored_step(A[~use], g[~use])
        S = torch.empty(*A.shape[:-2], k, k, dtype=A.dtype)
        if use.any():
            eye = torch.eye(A.shape[-1], dtype=A.dtype)[:, :k].expand(int(use.sum()), -1, -1)
            W = torch.linalg.solve_triangular(L[use], eye, upper=False)  # L⁻¹ E_k
            S[use] = W.transpose(-1, -2) @ W  # [A⁻¹]_{:k, :k}
        if (~use).any():
            lam, V = torch.linalg.eigh(A[~use])
            S[~use] = ((V / eigenvalue_floor(lam)[..., None, :]) @ V.transpose(-1, -2))[..., :k, :k]
        Ls = torch.linalg.cholesky(S)
        z = torch.linalg.solve_triangular(Ls, resid[..., :k, None], upper=False)[..., 0]
        if whitened:
            return z, pd
        return -0.5 * z.pow(2).sum(-1), -2 * torch.log(torch.diagonal(Ls, dim1=-2, dim2=-1)).sum(-1), pd

    def first_action_residuals(self, alpha) -> torch.Tensor:
        """Whitened residuals ``z = S^{-1/2}(a − μ(α))`` (N, k) of each window's first action at alpha
        (N,) [rad] (μ the plan's first action, S its marginal covariance at the expansion point,
        ``Q(α) = −½|z|²``, k = 2 or 1 axes; tastes assumed): given α, β, ``√β z`` ~ N(0, I), independent
        along a track under the model. NaN on censored windows and where −H is not positive definite."""
        if self.scoring != "first-action":
            raise ValueError(f"first_action_residuals: needs scoring='first-action', found {self.scoring!r}")
        a = torch.as_tensor(np.asarray(alpha, dtype=np.float64)).reshape(-1)
        if len(a) != (N := len(self.windows)):
            raise ValueError(f"first_action_residuals: alpha must have one angle per window ({N}), found {len(a)}")
        z = torch.full((N, self.dof), math.nan, dtype=torch.float64)
        if self.laplace == "optimum":
            solver = self._solver()
            for j in range(0, N, _OPT_BLOCK):
                win = torch.arange(j, min(N, j + _OPT_BLOCK))
                res = solver.solve(a[win][:, None].contiguous(), win)
                resid = (solver.u_demo[win] - res["u"])[:, self._entries]
                zz, pd = self._first_action_restricted(res["A"], None, resid, None, (res["L"], res["chol_ok"]), True)
                z[win] = torch.where((pd & res["converged"])[:, None], zz, torch.full_like(zz, math.nan))
        else:
            _, grad, hess = self.groups
            zz, pd = self._first_action_restricted(-trig_combine(hess, a[None])[0], trig_combine(grad, a[None])[0],
                                                   None, None, whitened=True)
            z = torch.where(pd[:, None], zz, z)
        z[self.censored] = math.nan
        return z

    def log_prob(self, alpha: torch.Tensor) -> torch.Tensor:
        """Direct (non-interpolated) ``log P`` at alpha (P, N) or (N,) [rad]; −inf outside the
        support (``indefinite="restrict"``)."""
        alpha = torch.as_tensor(alpha, dtype=torch.float64)
        squeeze = alpha.dim() == 1
        alpha = alpha[None] if squeeze else alpha
        parts = self.parts()  # the regularised windows and the support are known once the parts are
        q, ld = self.direct_parts(alpha, nuisance=True)
        dof = torch.full((alpha.shape[-1],), float(self.dof), dtype=torch.float64)
        if self.rationality is None:
            ll = q + 0.5 * ld - 0.5 * dof * _LOG2PI
        else:
            ll = self.rationality.marginal(q, ld, dof)
        ll = torch.where(self.censored, torch.zeros_like(ll), ll)  # censored: likelihood power 0
        ll = parts.data._mask(alpha, ll)
        return ll[0] if squeeze else ll

    def diagnostics(self) -> dict:
        """Regularised and censored windows and the largest interpolation error [nats]."""
        out = super().diagnostics()
        out["censored"] = np.flatnonzero(self.censored.numpy()).tolist()
        out["n_censored"] = int(self.censored.sum())
        out["n_newton_failures"] = int(self.newton_failures)  # (α, window) solves that did not converge
        return out

    def _solver(self) -> _OptimumSolver:
        if getattr(self, "_opt_solver", None) is None:
            self._opt_solver = _OptimumSolver(self.windows, self.reward, self.derivs, self.theta, self._entries,
                                              self.groups, self.step_weights, self.newton_steps)
        return self._opt_solver

    def _optimum_parts(self, alpha, floor=None):
        """Optimum expansion at alpha (P, N): Q = R(u) − R(u*(α)) and L = log|−H(u*)| (window
        scoring) or the first action's marginal parts, the nuisance statistics (P, N, E) or None,
        and pd (P, N), False where Newton did not
        reach a point with −H(u*) positive definite (the law's Laplace approximation does not
        exist there). Newton runs over the scored entries (the conditional optimum given the
        others, for one axis); see :class:`_OptimumSolver`. ``floor`` (N,): windows evaluated
        with the eigenvalue floor; ``"auto"``: those with an element not positive definite.

        Windows are solved in blocks of about :data:`_OPT_BLOCK` (α, window) elements, ordered
        by the number of neighbour slots they use (each block's context is trimmed to its
        maximum)."""
        P, N = alpha.shape
        solver = self._solver()
        order = torch.argsort(solver.slots, stable=True)
        q_all, ld_all = torch.empty(N, P, dtype=torch.float64), torch.empty(N, P, dtype=torch.float64)
        ok_all = torch.empty(N, P, dtype=torch.bool)
        E = self.n_stats
        st_all = torch.empty(N, P, E, dtype=torch.float64) if E else None
        at = alpha.T
        per = max(1, _OPT_BLOCK // P)
        old = self.indefinite == "floor"
        for j in range(0, N, per):
            win = order[j:j + per]
            res = solver.solve(at[win].contiguous(), win)
            n = win.repeat_interleave(P)
            A, L, pd = res["A"], res["L"], res["pd"]
            self.newton_failures += int((~res["converged"] & res["bounded"]).sum())
            if isinstance(floor, str):  # "auto": the floor on every α of a window with an indefinite one
                fl = (~pd.reshape(-1, P)).any(1).repeat_interleave(P)
            else:
                fl = None if floor is None else floor[n]
            resid = (solver.u_demo[n] - res["u"])[:, self._entries]
            if old:
                if self.scoring == "first-action":
                    q, ld = self._first_action_parts(A, resid)
                else:
                    _, ld, _ = _quad_logdet(A, A.new_zeros(A.shape[:-1]), fl)
                    q = res["q"]
            elif self.scoring == "first-action":
                q, ld, _ = self._first_action_restricted(A, None, resid, fl, chol=(L, res["chol_ok"]))
            else:
                q = res["q"]
                use = pd if fl is None else pd & ~fl
                ld = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
                if not bool(use.all()):
                    lam = torch.linalg.eigvalsh(A[~use])
                    ld[~use] = torch.log(eigenvalue_floor(lam)).sum(-1)
            q_all[win], ld_all[win], ok_all[win] = q.reshape(-1, P), ld.reshape(-1, P), pd.reshape(-1, P)
            if E:
                G = self._nuisance_G(at[win].reshape(-1), n, res["u"])
                st_all[win] = nuisance_terms(A, G, resid, self._first(), chol=(L, res["chol_ok"])).reshape(-1, P, E)
        return q_all.T, ld_all.T, ok_all.T, (None if st_all is None else st_all.transpose(0, 1))

    def _pd_at(self, alpha: torch.Tensor, win: torch.Tensor) -> torch.Tensor:
        """(M, G) bool: −H positive definite at the expansion point for window ``win[i]`` (M,)
        at the angles alpha (M, G) [rad]."""
        if self.laplace == "optimum":
            out = torch.empty(alpha.shape, dtype=torch.bool)
            per = max(1, _OPT_BLOCK // alpha.shape[1])
            for j in range(0, len(win), per):
                res = self._solver().solve(alpha[j:j + per].contiguous(), win[j:j + per])
                out[j:j + per] = res["pd"].reshape(-1, alpha.shape[1])
            return out
        _, _, hess = self.groups
        coef = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)  # (M, G, 3)
        k = hess.shape[-1]
        A = -torch.bmm(coef, hess[win].reshape(len(win), 3, k * k)).reshape(*alpha.shape, k, k)
        return torch.linalg.cholesky_ex(A)[1] == 0

    def _find_support(self, idx: torch.Tensor) -> list:
        """Support intervals of windows ``idx``: a :data:`_SUPPORT_SCAN`-point scan of
        [low, high], each change of status bisected :data:`_SUPPORT_BISECT` times (a gap
        narrower than the scan's spacing, 0.018 rad on the default support, can be missed); at
        the optimum :data:`_SUPPORT_SCAN_OPTIMUM` points (0.073 rad) and
        :data:`_SUPPORT_BISECT_OPTIMUM` bisection steps (to ~4e-9 rad)."""
        optimum = self.laplace == "optimum"
        return scan_support(self._pd_at, idx, self.low, self.high, _SUPPORT_SCAN_OPTIMUM if optimum else _SUPPORT_SCAN,
                            _SUPPORT_BISECT_OPTIMUM if optimum else _SUPPORT_BISECT)

    # ----------------------------------------------------------------- parts
    def _node_values(self, nodes: torch.Tensor):
        """Q, L (P, N) at shared nodes (P,) and, with ``indefinite="floor"``, the regularised
        windows (N,) (evaluated with the eigenvalue floor at every node: those where −H is not
        positive definite with margin at some node); with ``"restrict"``, pd (P, N) instead:
        where −H is positive definite (the values elsewhere are not used); last, the nuisance
        statistics (P, N, E) or None."""
        alpha = nodes[:, None].expand(-1, len(self.windows))
        old = self.indefinite == "floor"
        with torch.no_grad():
            if self.laplace == "demo" and self.scoring == "window":
                cert = _weyl_lower_bound(self.groups[2], nodes) > _MARGIN * REG_FLOOR if old else None
                qs, lds, bads = [], [], []
                for j in range(0, len(self.windows), _NODE_CHUNK):  # cache-sized blocks of windows
                    sl = slice(j, j + _NODE_CHUNK)
                    grp = tuple(t[sl] for t in self.groups)
                    if old:
                        q_j, ld_j, ok_j = demo_parts_at_nodes(grp, nodes, certified=cert[:, sl])
                        bad_j = ~ok_j.all(0)
                        if bad_j.any():  # smooth in α: the floor at every node of such a window
                            q_j, ld_j, _ = demo_parts_at_nodes(grp, nodes, certified=cert[:, sl], regularise=bad_j)
                    else:
                        A, g = _demo_at_nodes(grp, nodes)
                        quad, ld_j, bad_j = _restricted_quad_logdet(A, g, None)  # bad_j: pd (P, n)
                        q_j = -0.5 * quad
                    qs.append(q_j)
                    lds.append(ld_j)
                    bads.append(bad_j)
                stats = self._demo_stats(alpha) if self.nuisance is not None else None
                return torch.cat(qs, 1), torch.cat(lds, 1), torch.cat(bads, -1 if not old else 0), stats
            if old:
                ok = torch.ones(len(self.windows), dtype=torch.bool)
                for j in range(0, len(self.windows), _NODE_CHUNK):  # margin at the demonstration
                    sl = slice(j, j + _NODE_CHUNK)
                    A0, _ = _demo_at_nodes(tuple(t[sl] for t in self.groups), nodes)
                    _, info = torch.linalg.cholesky_ex(A0 - _MARGIN * REG_FLOOR * torch.eye(A0.shape[-1],
                                                                                          dtype=A0.dtype))
                    ok[sl] = (info == 0).all(0)
                self.regularised = ~ok
                q, ld, _, stats = self._eval(alpha, self.regularised)
                return q, ld, self.regularised, stats
            return self._eval(alpha, None)

    def _sub(self, idx, degree: int) -> LaplaceLikelihood:
        """The likelihood of windows ``idx`` at another interpolation degree (same derivatives)."""
        sw = None if self.step_weights is None else self.step_weights[idx]
        return LaplaceLikelihood(self.windows[idx], self.reward, laplace=self.laplace, low=self.low, high=self.high,
                                 degree=degree, step_weights=sw, derivatives=self.derivs[idx],
                                 newton_steps=self.newton_steps, actions=self.actions,
                                 rationality=self.rationality, scoring=self.scoring, indefinite=self.indefinite,
                                 censor=None, nuisance=self.nuisance)  # (only its node values are used; censoring applies to the parts)

    def _fill(self, q, ld, nodes, support):
        """Node values of restricted windows (columns of q, ld (P, n); their support table
        (n, J, 2)) made fit for a polynomial: outside the support −inf, then each part softly
        clipped at :data:`_CLIP_DEPTH` nats below its maximum over the support (softness
        :data:`_CLIP_SOFT`). Near a support boundary the Laplace log-likelihood falls to −inf
        (log|−H| → −∞, and at the demonstration gᵀ(−H)⁻¹g has a pole); the clip keeps the
        interpolant smooth and exact wherever a part is within ~_CLIP_DEPTH − 10 nats of its
        maximum, and the mask makes it −inf outside the support."""
        chk = ChebyshevLogLik(q.new_zeros(q.shape[1], 1), q.new_zeros(q.shape[1], 1), self.low, self.high,
                              q.new_zeros(q.shape[1]), support)
        inside = chk.inside(nodes[:, None].expand(-1, q.shape[1]))  # (P, n)
        out = []
        for v in (q, ld):
            v = torch.where(inside, v, torch.full_like(v, -math.inf))
            m = v.max(0).values - _CLIP_DEPTH
            out.append(m + _CLIP_SOFT * torch.nn.functional.softplus((v - m) / _CLIP_SOFT))
        return out

    def parts(self) -> LikelihoodParts:
        """The per-window interpolants of Q(α) and L(α) (built once, cached).

        The degree adapts per window: windows whose estimated interpolation error exceeds
        :data:`INTERP_TOL` nats at ``degree`` are refitted at twice the degree, up to
        :data:`MAX_DEGREE` (``degree_used`` (N,) records it; coefficient tables are padded with
        zeros to the largest degree used). With ``"restrict"`` the refinement reuses the nodes
        already evaluated (Chebyshev–Lobatto nodes of degree 2M contain those of degree M) and
        evaluates only the M new ones; a window whose law fails at a new node gets its support
        found then. With ``indefinite="restrict"``, windows with a node
        where −H is not positive definite are ``restricted``: their support is found
        (:meth:`_find_support`), both interpolants are fitted to clipped values (:meth:`_fill`)
        and masked outside it; a window whose support is empty (the law exists at no α of
        [low, high]) is an error."""
        if self._parts is None:
            restrict = self.indefinite == "restrict"
            nodes = ChebyshevLogLik.nodes(self.low, self.high, self.degree)
            q, ld, flag, st = self._node_values(nodes)
            q_raw, ld_raw, st_raw = q, ld, st  # (restricted windows' columns are replaced by filled copies below)
            support = None
            per = None
            if restrict:
                self.regularised = torch.zeros(len(self.windows), dtype=torch.bool)  # no floor is used
                bad = ~flag.all(0)
                if bad.any():
                    idx = torch.nonzero(bad)[:, 0]
                    found = self._find_support(idx)
                    empty = [int(i) for i, iv in zip(idx.tolist(), found, strict=True) if not iv]
                    if empty:
                        ids = self.windows.ids()
                        raise ValueError(
                            f"{len(empty)} window(s) have −H(α) positive definite at no α of [{self.low:.4g}, "
                            f"{self.high:.4g}] ({self.laplace} expansion): the MaxEnt law of their actions does not "
                            f"exist under this reward: {', '.join(ids[i] for i in empty[:8])}. Check the reward's "
                            f"weights (the effort weight keeps the law proper), or use "
                            f"LikelihoodSpec(indefinite='floor')")
                    per = [[(self.low, self.high)] for _ in range(len(self.windows))]
                    for i, iv in zip(idx.tolist(), found, strict=True):
                        per[i] = iv
                    support = _support_table(per, self.low, self.high)
                    if support is not None:
                        q, ld = q.clone(), ld.clone()
                        qi, ldi, st = self._baked(q[:, idx], ld[:, idx], st, idx)
                        q[:, idx], ld[:, idx] = self._fill(qi, ldi, nodes, support[idx])
            else:
                self.regularised = flag
            fq = ChebyshevLogLik.fit(q.T.contiguous(), self.low, self.high)
            fl = ChebyshevLogLik.fit(ld.T.contiguous(), self.low, self.high)
            fs = None if st is None else fit_stats(st, self.low, self.high)
            self.degree_used = torch.full((len(self.windows),), self.degree, dtype=torch.long)
            deg = self.degree
            todo = torch.nonzero(self._fit_error(fq, fl, q, ld, st, fs) > INTERP_TOL)[:, 0]
            qn, ldn = q_raw[:, todo], ld_raw[:, todo]  # raw node values of the windows still being refined
            sn = None if st_raw is None else st_raw[:, todo]
            while len(todo) and 2 * deg <= MAX_DEGREE:
                sub = self._sub(todo.numpy(), 2 * deg)
                if restrict:
                    # Chebyshev–Lobatto nodes nest: those of degree 2M are the M + 1 of degree M
                    # (even indices) and M new ones (odd indices); only the new ones are evaluated.
                    new_nodes = ChebyshevLogLik.nodes(self.low, self.high, 2 * deg)[1::2]
                    q_new, ld_new, pd_new, st_new = sub._node_values(new_nodes)
                    q2 = qn.new_empty(2 * deg + 1, len(todo))
                    ld2 = q2.clone()
                    q2[0::2], q2[1::2], ld2[0::2], ld2[1::2] = qn, q_new, ldn, ld_new
                    st2 = None
                    if sn is not None:
                        st2 = sn.new_empty(2 * deg + 1, len(todo), sn.shape[-1])
                        st2[0::2], st2[1::2] = sn, st_new
                    newly = ~pd_new.all(0)  # the law fails at a new node: find these windows' support
                    if support is not None:
                        newly &= ~_restricted_rows(support[todo], self.low, self.high)
                    if newly.any():
                        per = per or [[(self.low, self.high)] for _ in range(len(self.windows))]
                        for i, iv in zip(todo[newly].tolist(), self._find_support(todo[newly]), strict=True):
                            per[i] = iv
                        support = _support_table(per, self.low, self.high)
                else:
                    q2, ld2, flag2, st2 = sub._node_values(ChebyshevLogLik.nodes(self.low, self.high, 2 * deg))
                    self.regularised[todo] = flag2
                deg = 2 * deg
                qn, ldn, sn = q2, ld2, st2
                if support is not None:
                    rr = torch.nonzero(_restricted_rows(support[todo], self.low, self.high))[:, 0]
                    if st2 is not None and len(rr):
                        q2, ld2 = q2.clone(), ld2.clone()
                        q2[:, rr], ld2[:, rr], st2 = self._baked(q2[:, rr], ld2[:, rr], st2, rr)
                    q2, ld2 = self._fill(q2, ld2, ChebyshevLogLik.nodes(self.low, self.high, deg), support[todo])
                gq = ChebyshevLogLik.fit(q2.T.contiguous(), self.low, self.high)
                gl = ChebyshevLogLik.fit(ld2.T.contiguous(), self.low, self.high)
                fq, fl = (_pad(f, deg) for f in (fq, fl))
                pairs = [(fq, gq), (fl, gl)]
                gs = None
                if fs is not None:
                    fs = [_pad(f, deg) for f in fs]
                    gs = fit_stats(st2, self.low, self.high)
                    pairs += list(zip(fs, gs, strict=True))
                for f, g in pairs:
                    f.coeffs[todo], f.dcoeffs[todo], f.error[todo] = g.coeffs, g.dcoeffs, g.error
                self.degree_used[todo] = deg
                keep = self._fit_error(gq, gl, q2, ld2, st2, gs) > INTERP_TOL
                todo, qn, ldn = todo[keep], qn[:, keep], ldn[:, keep]
                sn = None if sn is None else sn[:, keep]
            if support is not None:
                fq, fl = fq.with_support(support), fl.with_support(support)
            nu = None
            if fs is not None:
                nu = NuisanceParts(fs, self.nuisance.variances, self.nuisance.names, self._offset())
            parts = LikelihoodParts(fq, fl, torch.full((len(self.windows),), float(self.dof), dtype=torch.float64),
                                    nu)
            if self.censored.any():  # constrained actions carry no evidence about the preference
                parts = parts.scaled((~self.censored).double())
            self._parts = parts
        return self._parts
