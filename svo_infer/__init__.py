"""svo-infer: Bayesian inverse-RL estimation of drivers' Social Value Orientation (SVO).

The SVO angle α [rad] weighs a driver's own reward against others':
``R_α = R_0 + cos α R_i + sin α R_g`` (0 individualistic, π/4 prosocial, π/2 altruistic).
Windows of a trajectory give a MaxEnt-IRL likelihood with a Laplace-approximated partition
function; a truncated-normal prior; batched HMC, Pyro NUTS or exact quadrature give the
posterior, with ArviZ diagnostics.

>>> import svo_infer as svo                                        # doctest: +SKIP
>>> tracks = svo.resample(svo.read_ngsim("trajectories-0400-0415.txt"), hz=5)  # doctest: +SKIP
>>> post = svo.estimate(svo.windows(tracks, vehicle_id=45))         # doctest: +SKIP
>>> post.summary()                                                  # doctest: +SKIP
"""

from svo_infer import sim
from svo_infer.analysis.events import find_merges
from svo_infer.analysis.validity import ValidityReport, validate_merges
from svo_infer.data import (
    Clips,
    DataError,
    Windows,
    assign_neighbours,
    atomic_write,
    cache_directory,
    clips,
    describe,
    read_commonroad,
    read_csp_mat,
    read_highd,
    read_interaction,
    read_ngsim,
    read_tracks,
    resample,
    split,
    windows,
)
from svo_infer.infer.estimate import IdentifiabilityWarning, estimate
from svo_infer.infer.posterior import (
    SVO_CLASSES,
    DiagnosticsWarning,
    Posterior,
    class_shares,
    load_posterior,
    svo_class,
)
from svo_infer.infer.samplers import HMC, NUTS, Grid, PaperHMC, Sampler
from svo_infer.model.constraints import ConstraintRule
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.likelihood import LikelihoodSpec, NuisancePrior, RationalityPrior
from svo_infer.model.priors import default_prior
from svo_infer.model.reward import RewardModel
from svo_infer.temporal.hmm import HMMPosterior, SwitchPrior
from svo_infer.temporal.sequential import TrackResult, track, track_windows
from svo_infer.temporal.updates import HMM, Exact, Forget, Moment, Paper, UpdateRule
from svo_infer.workflows.batch import estimate_dataset, local_client
from svo_infer.workflows.population import PopulationFit, fit_population
from svo_infer.workflows.reward_learning import FitResult, fit_reward

__version__ = "0.1.0"


def sample_data_path(name: str = "") -> str:
    """Path of a bundled sample file, e.g. ``sample_data_path("merge/ngsim_merge.txt")``."""
    from pathlib import Path

    path = Path(__file__).parent / "sample_data" / name
    if not path.exists():
        raise FileNotFoundError(f"no bundled sample {name!r} (have: merge/, highd/)")
    return str(path)


__all__ = [
    # data: readers, windows and clips
    "DataError",
    "read_tracks",
    "read_ngsim",
    "read_highd",
    "read_csp_mat",
    "read_interaction",
    "read_commonroad",
    "resample",
    "assign_neighbours",
    "describe",
    "Windows",
    "windows",
    "Clips",
    "clips",
    "split",
    "sample_data_path",
    # the model: reward, likelihood, prior
    "RewardModel",
    "LikelihoodSpec",
    "RationalityPrior",
    "NuisancePrior",
    "ConstraintRule",
    "TruncatedNormal",
    "default_prior",
    # estimation: samplers, one window set, the posterior
    "Sampler",
    "Grid",
    "HMC",
    "PaperHMC",
    "NUTS",
    "estimate",
    "Posterior",
    "load_posterior",
    "SVO_CLASSES",
    "svo_class",
    "class_shares",
    "IdentifiabilityWarning",
    "DiagnosticsWarning",
    # α over time: track and its update rules
    "track",
    "track_windows",
    "TrackResult",
    "HMMPosterior",
    "UpdateRule",
    "HMM",
    "SwitchPrior",
    "Exact",
    "Moment",
    "Forget",
    "Paper",
    # workflows: recordings in batch, reward learning, the population
    "estimate_dataset",
    "local_client",
    "fit_reward",
    "FitResult",
    "fit_population",
    "PopulationFit",
    # analysis: merge events and the validity of SVO for them
    "find_merges",
    "validate_merges",
    "ValidityReport",
    # files
    "atomic_write",
    "cache_directory",
    # the simulator (a module)
    "sim",
]

# Machinery that earlier releases exported from the root: importable from its sub-package;
# the root name still works, with a DeprecationWarning.
_MOVED = {
    "ChebyshevLogLik": "svo_infer.model.likelihood",
    "LaplaceLikelihood": "svo_infer.model.likelihood",
    "WindowLikelihood": "svo_infer.model.likelihood",
    "FEATURES": "svo_infer.model.reward",
    "TemporalAttention": "svo_infer.model.attention",
    "fit_truncated_normal": "svo_infer.model.distributions",
    "AlphaGrid": "svo_infer.temporal.hmm",
    "alpha_grid": "svo_infer.temporal.hmm",
    "HMMKernel": "svo_infer.temporal.hmm",
    "forward_backward": "svo_infer.temporal.hmm",
    "fit_rho": "svo_infer.temporal.hmm",
    "fit_rho_tau": "svo_infer.temporal.hmm",
    "marginal_log_likelihood": "svo_infer.workflows.reward_learning",
}
_RENAMED = {"merges": ("svo_infer.analysis.events", "find_merges")}


def __getattr__(name):
    import importlib
    import warnings

    if name in _MOVED:
        where = _MOVED[name]
        warnings.warn(f"svo_infer.{name} is deprecated; import it from {where}", DeprecationWarning,
                      stacklevel=2)
        return getattr(importlib.import_module(where), name)
    if name in _RENAMED:
        where, new = _RENAMED[name]
        warnings.warn(f"svo_infer.{name} is deprecated; use svo_infer.{new}", DeprecationWarning,
                      stacklevel=2)
        return getattr(importlib.import_module(where), new)
    raise AttributeError(f"module 'svo_infer' has no attribute {name!r}")
