r"""MaxEnt-IRL likelihood of a window's actions with a Laplace-approximated partition function.

``P(u | α) = exp(R_α(u)) / Z(α)``, ``Z(α) = ∫ exp(R_α(u')) du'``. With ``g, H`` the gradient and
Hessian of ``R_α`` w.r.t. ``u`` (d entries), two Laplace expansions of ``log Z``:

* ``laplace="demo"`` (Levine & Koltun 2012) — expand at the demonstration::

      log P ≈ ½ gᵀ H⁻¹ g + ½ log|−H| − (d/2) log 2π

* ``actions="longitudinal"`` scores the conditional law of the longitudinal actions given the
  observed lateral ones (the sub-blocks ``g_x``, ``H_xx`` in the demo formula — exact for a
  Gaussian): for data whose lateral motion is not a MaxEnt choice under this reward (scripted
  lane changes in the simulator, lane keeping that the reward does not model).

* ``laplace="optimum"`` — expand at the optimum ``u*(α)`` (damped Newton from the demo)::

      log P ≈ R_α(u) − R_α(u*) + ½ log|−H(u*)| − (d/2) log 2π

Both are exact when ``R_α`` is a concave quadratic in ``u``.

Because ``R_α = R_0 + cos α R_i + sin α R_g``, the per-group gradients and Hessians are computed
once per window (:meth:`svo_infer.model.reward.RewardModel.derivatives`); any α is then a weighted
sum. ``log P(u | α)`` is an analytic function of α on the support wherever ``−H(α) ≻ 0``, so it
is represented per window by a Chebyshev interpolant (:class:`ChebyshevLogLik`, degree
:data:`DEFAULT_DEGREE` = 32 by default, error estimate reported): the samplers then evaluate
``log P`` and ``d log P / dα`` in O(degree) per window and α.

One protocol, one home
----------------------
Every consumer (``estimate``, ``track``, ``fit_reward``, ``marginal_log_likelihood``,
``fit_population``) describes the likelihood by one value, :class:`LikelihoodSpec` (reward,
expansion, scored actions, interpolation degree, optional temporal attention), and works with
objects of the :class:`WindowLikelihood` protocol: ``low, high`` (support [rad]), ``len``,
``log_prob(alpha)`` (direct, batched), ``interpolant()``, ``__call__`` (interpolated value and
derivative), ``regularised`` (N,) and ``diagnostics()``; ``subset``, ``scaled`` (likelihood
powers) and ``composite`` (sums over a track's windows) derive new likelihoods of the same
protocol (:class:`InterpolatedLikelihood`). :class:`LaplaceLikelihood` is the one that
computes; :func:`laplace_at_nodes` is its differentiable node evaluation, shared with reward
learning.

Where the law does not exist (``LikelihoodSpec(indefinite=...)``)
-----------------------------------------------------------------
``indefinite="restrict"`` (default): an α where ``−H(α)`` at the expansion point is not positive
definite — at the demonstration, or for the optimum expansion where Newton reaches no point
with ``−H(u*)`` positive definite or where the quadratic part of ``−H`` is not (``R_α`` then is
not bounded above) — has likelihood 0 (log-likelihood −inf). Such windows are *restricted*
(``restricted``, ``diagnostics()["restricted"]``); their support is found on a 257-point scan (65 at the optimum)
with every boundary bisected (:meth:`WindowLikelihood.support_intervals`,
:meth:`WindowLikelihood.support_report`: the share excluded and the outer bounds), their
interpolants are fitted to node values softly clipped :data:`_CLIP_DEPTH` nats below each part's
maximum (the Laplace log-likelihood falls to −inf at a support boundary) and masked outside the
support; subsets, powers and composites carry the support (a composite: the intersection). The
exact grid respects it (zero density); HMC, PaperHMC and NUTS refuse restricted windows with a
``ValueError``. A window whose law exists at no α of the support is an error.

``indefinite="floor"`` (the first release's rule, smooth in α, counted): a window whose ``−H(α)``
is not positive definite with margin ``REG_FLOOR`` at every interpolation node is regularised at
all α by a softplus floor on the eigenvalues of ``−H(α)``: ``λ ↦ ε + ε·softplus((λ − ε)/ε)`` with
``ε = REG_FLOOR`` (``≈ λ`` for ``λ ≫ ε``). Such windows are listed in
``diagnostics["regularised"]``; the likelihood is finite everywhere (but the law it stands for
does not exist where −H is indefinite).

The driver's own tastes (``LikelihoodSpec(nuisance=...)``, :mod:`~svo_infer.model.likelihood.nuisance`)
------------------------------------------------------------------------------------------------------
The desired speed and the weight of the speed-tracking term are per-driver nuisance parameters,
integrated out in closed form (a Gaussian prior conjugate to the rationality β; one value per
driver along a track): the data term and log-determinant that enter the likelihood are Q', L'
(:meth:`LikelihoodParts.terms`), and posteriors carry draws of ``desired_speed`` and ``progress``.

Cost of the optimum expansion
-----------------------------
``_OptimumSolver`` solves all (node, window) elements of a block at once: the quadratic features
are an exact second-order expansion about the demonstration (known from the window's
derivatives), only the non-quadratic ones are re-evaluated per Newton step (their few local
components, no per-feature Hessian), the first step uses the demonstration's group derivatives,
and each step evaluates the derivatives at the full step's point (its Cholesky factor is reused
for the log-determinant). On HighD windows that is ≈ 2 feature evaluations and 3 Cholesky
factorisations per (node, window); measured ≈ 4.5× the demo expansion (docs/model.md).
"""

from svo_infer.model.likelihood.base import (  # noqa: F401
    InterpolatedLikelihood,
    LikelihoodParts,
    WindowLikelihood,
)
from svo_infer.model.likelihood.constants import (  # noqa: F401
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
    INDEFINITE_RULES,
    INTERP_TOL,
    LAPLACE_MODES,
    MAX_DEGREE,
    REG_FLOOR,
    SCORINGS,
)
from svo_infer.model.likelihood.interpolant import (  # noqa: F401
    _DIRECT_MAX,
    ChebyshevLogLik,
    _clenshaw1,
    _clenshaw2,
    _pad,
)
from svo_infer.model.likelihood.laplace import (  # noqa: F401
    _LaplaceNodes,
    demo_parts,
    demo_parts_at_nodes,
    laplace_at_nodes,
    laplace_log_likelihood,
    select_actions,
)
from svo_infer.model.likelihood.linalg import (  # noqa: F401
    _chol_solve,
    _demo_at_nodes,
    _floored_inverse,
    _floored_solve,
    _floored_step,
    _quad_logdet,
    _restricted_quad_logdet,
    _weyl_lower_bound,
    eigenvalue_floor,
)
from svo_infer.model.likelihood.newton import (  # noqa: F401
    _NEWTON_TOL,
    _OPT_BLOCK,
    _OptimumSolver,
)
from svo_infer.model.likelihood.nuisance import (  # noqa: F401
    NUISANCE_NAMES,
    NuisanceParts,
    NuisancePrior,
)
from svo_infer.model.likelihood.spec import (  # noqa: F401
    NAMED_CONFIGURATIONS,
    LikelihoodSpec,
    RationalityPrior,
    as_spec,
)
from svo_infer.model.likelihood.support import (  # noqa: F401
    _composite_support,
    _composite_table,
    _full_support,
    _intersect,
    _restricted_rows,
    _support_table,
    support_intervals,
)
from svo_infer.model.likelihood.window import (  # noqa: F401
    LaplaceLikelihood,
)

__all__ = [
    "DEFAULT_DEGREE",
    "LikelihoodSpec",
    "NAMED_CONFIGURATIONS",
    "RationalityPrior",
    "NuisancePrior",
    "NuisanceParts",
    "NUISANCE_NAMES",
    "LikelihoodParts",
    "WindowLikelihood",
    "LaplaceLikelihood",
    "InterpolatedLikelihood",
    "ChebyshevLogLik",
    "REG_FLOOR",
    "LAPLACE_MODES",
    "ACTION_SETS",
    "laplace_log_likelihood",
    "laplace_at_nodes",
    "demo_parts",
    "demo_parts_at_nodes",
    "select_actions",
    "eigenvalue_floor",
    "support_intervals",
    "INDEFINITE_RULES",
]

