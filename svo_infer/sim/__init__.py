"""Simulator of drivers with known SVO (receding-horizon MaxEnt planning with the
estimator's reward family ``R_α``) among IDM background traffic; seeded scenarios (a
multi-lane highway and a merge shaped like the paper's case study) and writers of NGSIM and
HighD files plus a truth table; simulated prediction clips with true α and SVO posterior
draws (:func:`prediction_dataset`), and two-interaction scenes whose earlier meeting reveals
the SVO that the later one depends on (:func:`interaction_dataset`); a simulated INTERACTION
merge location with the published recordings' quirks (:func:`write_merge_location`). See
:mod:`svo_infer.sim.core` for the conventions.

May import: every layer below (:mod:`svo_infer.data` … :mod:`svo_infer.temporal`); not
:mod:`svo_infer.analysis`, :mod:`svo_infer.workflows` or the CLI. ``diffusion`` imports it.
"""

from svo_infer.sim.core import (
    HORIZON,
    LANE_WIDTH,
    Vehicle,
    alpha_at,
    lane_centre,
    min_gap,
    simulate,
)
from svo_infer.sim.idm import IDM_DEFAULTS, SAFETY_DEFAULTS, idm_accel
from svo_infer.sim.interactions import (
    InteractionData,
    interaction_chunk,
    interaction_dataset,
    interaction_scenes,
)
from svo_infer.sim.io import FORMATS, write_scenario
from svo_infer.sim.location import LOCATION, write_merge_location
from svo_infer.sim.planner import maxent_plan, plan_windows
from svo_infer.sim.prediction import (
    PREDICTION_ALPHAS,
    PREDICTION_REWARD,
    PredictionData,
    prediction_dataset,
    prediction_scenes,
)
from svo_infer.sim.scenarios import (
    DEFAULT_ALPHAS,
    MERGE_EGO,
    MERGE_REWARD_SCALE,
    MERGE_TARGET,
    highway,
    merge,
    merge_reward,
    queue,
)

__all__ = [
    "write_merge_location",
    "LOCATION",
    "Vehicle",
    "simulate",
    "highway",
    "merge",
    "queue",
    "merge_reward",
    "MERGE_REWARD_SCALE",
    "write_scenario",
    "maxent_plan",
    "plan_windows",
    "idm_accel",
    "alpha_at",
    "lane_centre",
    "min_gap",
    "IDM_DEFAULTS",
    "SAFETY_DEFAULTS",
    "DEFAULT_ALPHAS",
    "MERGE_TARGET",
    "MERGE_EGO",
    "LANE_WIDTH",
    "HORIZON",
    "FORMATS",
    "prediction_dataset",
    "prediction_scenes",
    "PredictionData",
    "PREDICTION_ALPHAS",
    "PREDICTION_REWARD",
    "interaction_dataset",
    "interaction_chunk",
    "interaction_scenes",
    "InteractionData",
]
