"""The likelihood protocol: LikelihoodParts, WindowLikelihood and the derived InterpolatedLikelihood."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from svo_infer.model.likelihood.constants import _LOG2PI, INTERP_TOL, MAX_DEGREE
from svo_infer.model.likelihood.interpolant import ChebyshevLogLik, _pad, evaluate_many
from svo_infer.model.likelihood.nuisance import _MEMO_SIZE, NuisanceParts, memo_key
from svo_infer.model.likelihood.spec import RationalityPrior
from svo_infer.model.likelihood.support import (
    _composite_support,
    _composite_table,
    support_intervals,
)


@dataclass
class LikelihoodParts:
    """The α-dependent parts of a Laplace likelihood, per window, as Chebyshev interpolants:

    ``log P(u | α, β) = β Q(α) + (dof/2) log β + ½ L(α) − (dof/2) log 2π``

    data : Q(α) ≤ 0, the data term (demo: ``−½ gᵀ(−H)⁻¹g``; optimum: ``R(u) − R(u*(α))``) [nats]
    logdet : L(α) = ``log|−H(α)|`` (the normaliser's α-dependence)
    dof : (N,) number of scored action entries (times any likelihood power)
    nuisance : :class:`~svo_infer.model.likelihood.nuisance.NuisanceParts` or None — the
        statistics of the driver's integrated tastes (desired speed, progress); then the data
        term and log-determinant that enter the likelihood are Q', L' (:meth:`terms`)

    Every operation on likelihoods (subsets, powers, sums along a track) is linear in the parts.
    """

    data: ChebyshevLogLik
    logdet: ChebyshevLogLik
    dof: torch.Tensor
    nuisance: NuisanceParts | None = None
    _memo: dict = field(default_factory=dict, repr=False, compare=False)

    def __len__(self):
        return len(self.data)

    def subset(self, idx) -> LikelihoodParts:
        nu = None if self.nuisance is None else self.nuisance.subset(idx)
        return LikelihoodParts(self.data[idx], self.logdet[idx], self.dof[idx], nu)

    def scaled(self, w) -> LikelihoodParts:
        w = torch.as_tensor(w, dtype=torch.float64)
        nu = None if self.nuisance is None else self.nuisance.scaled(w)
        return LikelihoodParts(self.data.scaled(w), self.logdet.scaled(w), self.dof * w, nu)

    def terms(self, alpha: torch.Tensor, masked: bool = True):
        """The data term and log-determinant (..., N) that enter the likelihood at alpha (..., N)
        [rad]: Q, L, or with integrated nuisance Q', L' (module :mod:`~svo_infer.model.likelihood.nuisance`);
        ``masked=False`` ignores the support. The last angles' values are kept (the draws of
        one posterior are evaluated several times: β | α, ν | α, the predictive checks)."""
        key = memo_key(alpha)
        if key is not None and key in self._memo:
            out = self._memo[key]
        else:
            out = self._terms(alpha)
            if key is not None:
                while len(self._memo) >= _MEMO_SIZE:
                    self._memo.pop(next(iter(self._memo)))
                self._memo[key] = out
        if masked and self.data.support is not None:  # −inf outside the support
            out = (self.data._mask(alpha, out[0]), self.logdet._mask(alpha, out[1]))
        return out

    def _terms(self, alpha: torch.Tensor):
        """Q, L (or Q', L') at alpha, ignoring the support."""
        tables = [self.data, self.logdet] + ([] if self.nuisance is None else self.nuisance.stats)
        vals = evaluate_many(tables, alpha)  # (..., N, 2 + E)
        q, ld = vals[..., 0], vals[..., 1]
        if self.nuisance is None:
            return q, ld
        return self.nuisance.apply(q, ld, alpha, stats=vals[..., 2:])

    def composite(self, sequences, lam: float) -> LikelihoodParts:
        def comp(c: ChebyshevLogLik) -> ChebyshevLogLik:
            return ChebyshevLogLik(_composite_table(c.coeffs, sequences, lam),
                                   _composite_table(c.dcoeffs, sequences, lam), c.low, c.high,
                                   _composite_table(c.error, sequences, lam), _composite_support(c, sequences))

        nu = None
        if self.nuisance is not None:
            rows = torch.as_tensor(np.concatenate([np.asarray(q, dtype=np.int64) for q in sequences]))
            nu = self.nuisance.composite(comp, rows)
        return LikelihoodParts(comp(self.data), comp(self.logdet), _composite_table(self.dof, sequences, lam), nu)

    @property
    def support(self) -> torch.Tensor | None:
        """(N, J, 2) support table (see :class:`ChebyshevLogLik`) or None (no restriction)."""
        return self.data.support

    def value(self, alpha: torch.Tensor, rationality: RationalityPrior | None = None,
              masked: bool = True) -> torch.Tensor:
        """log-likelihood at alpha (..., N): β = 1, or the β-marginal under ``rationality``;
        ``masked=False`` ignores the support (the smooth extension the interpolants fit)."""
        q, ld = self.terms(alpha, masked)
        if rationality is None:
            return q + 0.5 * ld - 0.5 * self.dof * _LOG2PI
        return rationality.marginal(q, ld, self.dof)


# ---------------------------------------------------------------------------- protocol
class WindowLikelihood:
    """The likelihood protocol: per-window ``log P(u_n | α)`` on the support [low, high].

    Subclasses provide :meth:`parts` and set ``low, high, laplace, degree, rationality`` and
    ``regularised`` ((N,) bool, windows evaluated with the eigenvalue floor). The α-likelihood
    (β = 1, or β integrated out under ``rationality``) is interpolated from the parts.
    """

    low: float
    high: float
    laplace: str
    degree: int
    rationality: RationalityPrior | None = None
    regularised: torch.Tensor
    _interp: ChebyshevLogLik | None = None

    def __len__(self) -> int:
        return len(self.parts())

    def parts(self) -> LikelihoodParts:  # pragma: no cover - abstract
        raise NotImplementedError

    def interpolant(self) -> ChebyshevLogLik:
        """The per-window Chebyshev interpolant of the α-likelihood (built once, cached)."""
        if self._interp is None:
            p = self.parts()

            def fit(idx, degree):
                part = p.subset(idx)
                nodes = ChebyshevLogLik.nodes(self.low, self.high, degree)
                vals = part.value(nodes[:, None].expand(-1, len(part)), self.rationality, masked=False)  # (P, n)
                return ChebyshevLogLik.fit(vals.T.contiguous(), self.low, self.high)

            # each window at its own parts' degree (the last nonzero coefficient; tables are padded to
            # the batch's largest), so that a window's interpolant does not depend on the others
            nz = (p.data.coeffs != 0) | (p.logdet.coeffs != 0)
            own = torch.where(nz.any(1), nz.shape[1] - 1 - nz.flip(1).int().argmax(1), 0).clamp(min=4)
            zeros = p.data.coeffs.new_zeros(len(p), 5)
            interp = ChebyshevLogLik(zeros, zeros.clone(), self.low, self.high, zeros[:, 0].clone())

            def put(idx, d):
                nonlocal interp
                g = fit(idx, d)
                interp = _pad(interp, max(d, interp.coeffs.shape[1] - 1))
                g = _pad(g, interp.coeffs.shape[1] - 1)
                interp.coeffs[idx], interp.dcoeffs[idx], interp.error[idx] = g.coeffs, g.dcoeffs, g.error

            for d in torch.unique(own).tolist():
                put(torch.nonzero(own == d)[:, 0], d)
            # the β-marginal and the nuisance integral are smooth but nonlinear maps of the parts: a window whose own error exceeds
            # INTERP_TOL / 10 is refitted at twice its degree, per window; the parts' interpolants are
            # cheap to evaluate anywhere
            nonlinear = self.rationality is not None or p.nuisance is not None  # the value is not linear in the parts
            todo = torch.nonzero(interp.error > 0.1 * INTERP_TOL)[:, 0] if nonlinear else []
            while len(todo):
                deg = torch.minimum(2 * own[todo], torch.tensor(MAX_DEGREE))
                keep = deg > own[todo]
                todo, deg = todo[keep], deg[keep]
                for d in torch.unique(deg).tolist():
                    put(todo[deg == d], d)
                own[todo] = deg
                todo = todo[interp.error[todo] > 0.1 * INTERP_TOL]
            # the error of the parts' interpolants carries over (the marginal is smooth in them)
            interp.error = interp.error + p.data.error + 0.5 * p.logdet.error
            self._interp = interp.with_support(p.support)
        return self._interp

    def __call__(self, alpha: torch.Tensor, with_grad: bool = True):
        """Interpolated ``log P`` (and ``d/dα``) at alpha (..., N) [rad]."""
        return self.interpolant()(alpha, with_grad)

    def log_prob(self, alpha: torch.Tensor) -> torch.Tensor:
        """``log P`` at alpha (P, N) or (N,) [rad] (the interpolant unless overridden)."""
        return self.interpolant()(torch.as_tensor(alpha, dtype=torch.float64), with_grad=False)

    def beta_conditional(self, alpha: torch.Tensor):
        """(shape, rate) of β | α, u (Gamma) at alpha (..., N); needs ``rationality``."""
        if self.rationality is None:
            raise ValueError("beta_conditional: this likelihood fixes β = 1 (no rationality prior)")
        p = self.parts()
        return self.rationality.conditional(p.terms(alpha)[0], p.dof)

    def support_intervals(self) -> list:
        """Per window, the intervals [(lo, hi), ...] [rad] of [low, high] where the law exists
        (−H(α) positive definite at the expansion point); the whole [low, high] unless
        ``indefinite="restrict"`` found α where it does not."""
        p = self.parts()
        return support_intervals(p.support, len(p), self.low, self.high)

    def support_report(self) -> dict:
        """Per-window support columns (N,) arrays: ``support_excluded`` (the fraction of
        [low, high] where the law does not exist, so the likelihood is 0), ``support_low``,
        ``support_high`` (the outermost bounds of the support [rad]) and
        ``support_intervals`` (the number of intervals it has)."""
        p = self.parts()
        if p.support is None:  # the common case: no window restricted
            n = len(p)
            return {"support_excluded": np.zeros(n), "support_low": np.full(n, self.low),
                    "support_high": np.full(n, self.high), "support_intervals": np.ones(n, dtype=np.int64)}
        iv = self.support_intervals()
        width = self.high - self.low
        return {
            "support_excluded": np.array([1.0 - sum(b - a for a, b in w) / width for w in iv]).clip(0.0, 1.0),
            "support_low": np.array([w[0][0] if w else np.nan for w in iv]),
            "support_high": np.array([w[-1][1] if w else np.nan for w in iv]),
            "support_intervals": np.array([len(w) for w in iv], dtype=np.int64),
        }

    @property
    def restricted(self) -> torch.Tensor:
        """(N,) bool: windows whose support is not the whole [low, high]."""
        sup = self.parts().support
        if sup is None:
            return torch.zeros(len(self), dtype=torch.bool)
        return torch.as_tensor(self.support_report()["support_excluded"] > 0)

    def diagnostics(self) -> dict:
        """Regularised and support-restricted windows and the largest interpolation error [nats]."""
        interp = self.interpolant()
        restricted = self.restricted
        return {
            "regularised": np.flatnonzero(self.regularised.numpy()).tolist(),
            "n_regularised": int(self.regularised.sum()),
            "restricted": np.flatnonzero(restricted.numpy()).tolist(),
            "n_restricted": int(restricted.sum()),
            "max_interp_error": float(interp.error.max()) if len(interp) else 0.0,
        }

    def _derived(self, parts: LikelihoodParts, regularised) -> InterpolatedLikelihood:
        out = InterpolatedLikelihood(parts, self.laplace, self.degree, regularised, self.rationality)
        if getattr(self, "scoring", None) is not None:  # a subset, power or composite scores as its source
            out.scoring = self.scoring
        return out

    def subset(self, idx) -> InterpolatedLikelihood:
        """The likelihoods of windows ``idx``."""
        idx = torch.as_tensor(np.asarray(idx, dtype=np.int64))
        return self._derived(self.parts().subset(idx), self.regularised[idx])

    def scaled(self, power) -> InterpolatedLikelihood:
        """Each window's likelihood raised to ``power`` (N,) (composite-likelihood weights)."""
        return self._derived(self.parts().scaled(power), self.regularised)

    def composite(self, sequences, lam: float = 1.0) -> InterpolatedLikelihood:
        """``Σ_{j≤k} λ^{k−j} log L_{s_j}`` for every prefix k of every sequence of window indices.

        One row per entry of the concatenated sequences, in that order; a row is regularised
        when any window of its prefix is. With a rationality prior the windows of a prefix share
        one β (a driver's noise level), integrated out in closed form.
        """
        reg = _composite_table(self.regularised.double(), sequences, 1.0) > 0
        return self._derived(self.parts().composite(sequences, lam), reg)


class InterpolatedLikelihood(WindowLikelihood):
    """A likelihood given by its parts' interpolants (a subset, power or composite of another
    likelihood's; see :meth:`WindowLikelihood.composite`). A bare :class:`ChebyshevLogLik` of
    log-likelihood values is accepted too (as a data term with no log-determinant)."""

    def __init__(self, parts, laplace: str = "demo", degree: int | None = None,
                 regularised: torch.Tensor | None = None, rationality: RationalityPrior | None = None):
        if isinstance(parts, ChebyshevLogLik):
            zero = ChebyshevLogLik(torch.zeros_like(parts.coeffs), torch.zeros_like(parts.dcoeffs), parts.low,
                                   parts.high, torch.zeros_like(parts.error))
            parts = LikelihoodParts(parts, zero, torch.zeros(len(parts), dtype=torch.float64))
        self._parts = parts
        self.low, self.high = parts.data.low, parts.data.high
        self.laplace = laplace
        self.degree = int(degree if degree is not None else parts.data.coeffs.shape[1] - 1)
        self.rationality = rationality
        n = len(parts)
        self.regularised = (torch.zeros(n, dtype=torch.bool) if regularised is None
                            else torch.as_tensor(regularised, dtype=torch.bool))
        self._interp = None

    def parts(self) -> LikelihoodParts:
        return self._parts
