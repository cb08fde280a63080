"""The feature registries: the paper's (:data:`PAPER_FEATURES`, the default
:data:`FEATURE_SPECS`) and the response reward's (:data:`RESPONSE_FEATURES`), the named sets a
saved model records (:data:`FEATURE_SETS`), their validation and what is derived from a
registry (names, groups, default weights)."""

from __future__ import annotations

from collections.abc import Sequence

from svo_infer.model.reward.ego_features import Accel, Effort, Jerk, Lateral, Speed
from svo_infer.model.reward.features import LOCAL_DIM, R0, RG, RI, Feature
from svo_infer.model.reward.merge_features import MergerGap
from svo_infer.model.reward.neighbour_features import (
    Clearance,
    FollowerBraking,
    GapAhead,
    Headway,
    LaneChange,
    Proximity,
)

__all__ = [
    "PAPER_FEATURES",
    "RESPONSE_FEATURES",
    "RESPONSE_V1_FEATURES",
    "FEATURE_SPECS",
    "FEATURE_SETS",
    "feature_set_name",
    "check_features",
    "feature_names",
    "feature_groups",
    "FEATURES",
    "GROUPS",
    "default_weights",
]

#: The paper's reward (the default registry): R_g holds the ego's own margins to neighbours
#: frozen at their observed states.
PAPER_FEATURES: tuple[Feature, ...] = (
    Effort(),
    Speed(),
    Accel(),
    Jerk(),
    Lateral(),
    Proximity(),
    Headway(),
    LaneChange(),
)

#: The first response reward (saved files name it ``"response-v1"``, or ``"response"`` with its
#: feature names): R_g is the followers' IDM braking under the ego's plan only.
RESPONSE_V1_FEATURES: tuple[Feature, ...] = (
    Effort(),
    Speed(),
    Accel(),
    Jerk(),
    Lateral(),
    Clearance(),
    GapAhead(),
    FollowerBraking(),
)

#: The response reward (:meth:`RewardModel.response`): R_g is the followers' IDM braking under
#: the ego's plan and the braking a merger's cut-in would cost the ego (the merger's gap), the
#: ego's own headway is in R_i and collision clearance in R_0.
RESPONSE_FEATURES: tuple[Feature, ...] = (*RESPONSE_V1_FEATURES, MergerGap())

#: The registry: every reward feature, in the order of :data:`FEATURES` and of the F axis.
FEATURE_SPECS: tuple[Feature, ...] = PAPER_FEATURES

#: The named feature sets, by the name a saved model records (``"features"`` key).
FEATURE_SETS: dict[str, tuple[Feature, ...]] = {
    "paper": PAPER_FEATURES,
    "response": RESPONSE_FEATURES,
    "response-v1": RESPONSE_V1_FEATURES,
}


def feature_set_name(features: Sequence[Feature]) -> str | None:
    """The name in :data:`FEATURE_SETS` of a registry equal to ``features``, else None."""
    features = tuple(features)
    for name, specs in FEATURE_SETS.items():
        if features == specs:
            return name
    return None


def check_features(features: Sequence[Feature]) -> tuple[Feature, ...]:
    """Validate a feature registry (unique names, groups in {0, 1, 2}, components in 0..7)."""
    features = tuple(features)
    names = [f.name for f in features]
    if not names or len(set(names)) != len(names) or not all(names):
        raise ValueError(f"features: names must be nonempty and unique, found {names}")
    for f in features:
        if f.group not in (R0, RI, RG):
            raise ValueError(f"feature {f.name!r}: group must be 0, 1 or 2, found {f.group}")
        if not f.components or not all(0 <= c < LOCAL_DIM for c in f.components):
            raise ValueError(f"feature {f.name!r}: components must be in 0..{LOCAL_DIM - 1}")
    return features


def feature_names(features: Sequence[Feature] = FEATURE_SPECS) -> tuple[str, ...]:
    """The names of a registry, in order."""
    return tuple(f.name for f in features)


def feature_groups(features: Sequence[Feature] = FEATURE_SPECS) -> dict[str, int]:
    """``{name: group}`` of a registry (0: R_0, 1: R_i, 2: R_g)."""
    return {f.name: f.group for f in features}


FEATURES = feature_names(FEATURE_SPECS)
GROUPS = feature_groups(FEATURE_SPECS)  # 0: R_0, 1: R_i, 2: R_g


def default_weights(features: Sequence[Feature] = FEATURE_SPECS) -> dict[str, float]:
    """Documented default feature weights θ (dimensionless; features are standardised).

    Each feature's ``default_weight``: effort 5 (R_0); speed 4, accel 1, jerk 0.25, lateral 1
    (R_i); proximity 6, headway 2, lane_change 1 (R_g). In :data:`RESPONSE_FEATURES`:
    clearance 6 (R_0), gap_ahead 2 (R_i), follower_braking 0.25 and merger_gap 0.25 (R_g).
    """
    return {f.name: float(f.default_weight) for f in features}
