"""The statistical model of one driver, without inference: the double-integrator actions come from
:mod:`svo_infer.data`; here live the reward features and :class:`RewardModel` (``reward``), the
MaxEnt-IRL likelihood with its Laplace-approximated partition function, its specification
:class:`LikelihoodSpec` and the Chebyshev interpolant in α (``likelihood``), the truncated
normal (``distributions``), priors (``priors``), safety constraints (``constraints``) and the
temporal attention over windows (``attention``).

May import: :mod:`svo_infer.data`. Never imports a sampler, a tracking rule or an analysis.
"""

from svo_infer.model.attention import (
    TemporalAttention,
)
from svo_infer.model.constraints import (
    ConstraintRule,
)
from svo_infer.model.distributions import (
    TruncatedNormal,
    fit_truncated_normal,
    log_diff_ndtr,
    max_truncated_normal_variance,
    ndtri_log,
)
from svo_infer.model.likelihood import (
    ACTION_SETS,
    DEFAULT_DEGREE,
    INDEFINITE_RULES,
    LAPLACE_MODES,
    NAMED_CONFIGURATIONS,
    REG_FLOOR,
    ChebyshevLogLik,
    InterpolatedLikelihood,
    LaplaceLikelihood,
    LikelihoodParts,
    LikelihoodSpec,
    RationalityPrior,
    WindowLikelihood,
    demo_parts,
    demo_parts_at_nodes,
    eigenvalue_floor,
    laplace_at_nodes,
    laplace_log_likelihood,
    select_actions,
    support_intervals,
)
from svo_infer.model.priors import (
    as_prior,
    default_prior,
)
from svo_infer.model.reward import (
    FEATURE_SETS,
    FEATURE_SPECS,
    FEATURES,
    GROUPS,
    PAPER_FEATURES,
    RESPONSE_FEATURES,
    RESPONSE_V1_FEATURES,
    Clearance,
    Feature,
    FeatureContext,
    FollowerBraking,
    GapAhead,
    LocalVariable,
    MergerGap,
    RewardDerivatives,
    RewardModel,
    check_features,
    default_weights,
    feature_groups,
    feature_names,
    feature_set_name,
    group_matrix,
    trig_combine,
)

__all__ = [
    "TruncatedNormal",
    "fit_truncated_normal",
    "max_truncated_normal_variance",
    "log_diff_ndtr",
    "ndtri_log",
    "default_prior",
    "as_prior",
    "ConstraintRule",
    "FEATURES",
    "FEATURE_SETS",
    "FEATURE_SPECS",
    "GROUPS",
    "PAPER_FEATURES",
    "RESPONSE_FEATURES",
    "RESPONSE_V1_FEATURES",
    "Clearance",
    "Feature",
    "FeatureContext",
    "FollowerBraking",
    "GapAhead",
    "LocalVariable",
    "MergerGap",
    "RewardDerivatives",
    "RewardModel",
    "check_features",
    "default_weights",
    "feature_groups",
    "feature_names",
    "feature_set_name",
    "group_matrix",
    "trig_combine",
    "DEFAULT_DEGREE",
    "LikelihoodSpec",
    "NAMED_CONFIGURATIONS",
    "RationalityPrior",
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
    "TemporalAttention",
]
