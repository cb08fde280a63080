"""α over time along a track: the sequential update rules (``sequential``: exact pooling, moment
matching, forgetting, the paper's Algorithm 1) and α(t) as a hidden Markov chain on an α grid
(``hmm``: kernel, exact forward–backward, switch-rate fitting), behind one entry point
:func:`track`.

May import: :mod:`svo_infer.data`, :mod:`svo_infer.model`, :mod:`svo_infer.infer`.
"""

from svo_infer.temporal.hmm import (
    TAU_CANDIDATES,
    AlphaGrid,
    HMMKernel,
    HMMPosterior,
    SwitchPrior,
    alpha_grid,
    beta_forward_backward,
    discrete_hmm_log_likelihood,
    fit_rho,
    fit_rho_tau,
    forward_backward,
    parse_hdi_set,
    sample_paths,
    summarise_marginals,
)
from svo_infer.temporal.sequential import (
    UPDATES,
    TrackResult,
    overlap_weights,
    track,
    track_windows,
)
from svo_infer.temporal.updates import (
    FORGET_MODES,
    HMM,
    OVERLAPS,
    UPDATE_RULES,
    Exact,
    Forget,
    Moment,
    Paper,
    UpdateRule,
    as_update,
)

__all__ = [
    "AlphaGrid",
    "alpha_grid",
    "HMMKernel",
    "HMMPosterior",
    "forward_backward",
    "discrete_hmm_log_likelihood",
    "fit_rho",
    "fit_rho_tau",
    "TAU_CANDIDATES",
    "beta_forward_backward",
    "summarise_marginals",
    "parse_hdi_set",
    "sample_paths",
    "SwitchPrior",
    "track",
    "track_windows",
    "TrackResult",
    "UPDATES",
    "UpdateRule",
    "HMM",
    "Exact",
    "Moment",
    "Forget",
    "Paper",
    "UPDATE_RULES",
    "as_update",
    "FORGET_MODES",
    "OVERLAPS",
    "overlap_weights",
]
