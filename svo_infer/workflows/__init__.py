"""Jobs over many windows or recordings: batch estimation of a dataset with a manifest, resume and
Dask (``batch``), reward learning by marginal likelihood (``reward_learning``), and the
hierarchical population model (``population``).

May import: every layer below (:mod:`svo_infer.data` … :mod:`svo_infer.temporal`); not
:mod:`svo_infer.analysis`, :mod:`svo_infer.sim` or the CLI.
"""

from svo_infer.workflows.batch import (
    MANIFEST_VERSION,
    estimate_dataset,
    local_client,
)
from svo_infer.workflows.population import (
    PopulationFit,
    fit_population,
    population_model,
)
from svo_infer.workflows.reward_learning import (
    IDENTIFIABLE,
    LEARNABLE,
    REGULARISED_WARN,
    SMOOTHED_FEATURES,
    SMOOTHING_STEPS,
    FitResult,
    fit_reward,
    learning_spec,
    marginal_log_likelihood,
)

__all__ = [
    "estimate_dataset",
    "local_client",
    "MANIFEST_VERSION",
    "fit_reward",
    "FitResult",
    "marginal_log_likelihood",
    "learning_spec",
    "LEARNABLE",
    "IDENTIFIABLE",
    "REGULARISED_WARN",
    "SMOOTHING_STEPS",
    "SMOOTHED_FEATURES",
    "fit_population",
    "population_model",
    "PopulationFit",
]
