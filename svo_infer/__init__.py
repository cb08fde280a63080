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

from svo_infer.analysis.events import merges
from svo_infer.analysis.validity import ValidityReport, validate_merges
from svo_infer.data import (
    Clips,
    DataError,
    Windows,
    assign_neighbours,
    clips,
    describe,
    read_csp_mat,
    read_highd,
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
from svo_infer.model.attention import TemporalAttention
from svo_infer.model.constraints import ConstraintRule
from svo_infer.model.distributions import TruncatedNormal, fit_truncated_normal
from svo_infer.model.likelihood import (
    ChebyshevLogLik,
    LaplaceLikelihood,
    LikelihoodSpec,
    RationalityPrior,
    WindowLikelihood,
)
from svo_infer.model.priors import default_prior
from svo_infer.model.reward import FEATURES, RewardModel
from svo_infer.temporal.hmm import (
    AlphaGrid,
    HMMKernel,
    HMMPosterior,
    alpha_grid,
    fit_rho,
    fit_rho_tau,
    forward_backward,
)
from svo_infer.temporal.sequential import TrackResult, track, track_windows
from svo_infer.workflows.batch import estimate_dataset
from svo_infer.workflows.population import PopulationFit, fit_population
from svo_infer.workflows.reward_learning import FitResult, fit_reward, marginal_log_likelihood

__version__ = "0.1.0"


def sample_data_path(name: str = "") -> str:
    """Path of a bundled sample file, e.g. ``sample_data_path("merge/ngsim_merge.txt")``."""
    from pathlib import Path

    path = Path(__file__).parent / "sample_data" / name
    if not path.exists():
        raise FileNotFoundError(f"no bundled sample {name!r} (have: merge/, highd/)")
    return str(path)


__all__ = [
    # data
    "DataError",
    "read_tracks",
    "read_ngsim",
    "read_highd",
    "read_csp_mat",
    "resample",
    "assign_neighbours",
    "describe",
    "Windows",
    "windows",
    "Clips",
    "clips",
    "split",
    "sample_data_path",
    # distributions and priors
    "TruncatedNormal",
    "fit_truncated_normal",
    "default_prior",
    # estimation: reward, likelihood, samplers
    "RewardModel",
    "FEATURES",
    "LikelihoodSpec",
    "RationalityPrior",
    "ConstraintRule",
    "WindowLikelihood",
    "LaplaceLikelihood",
    "ChebyshevLogLik",
    "Sampler",
    "Grid",
    "HMC",
    "PaperHMC",
    "NUTS",
    "estimate",
    "IdentifiabilityWarning",
    # posterior
    "Posterior",
    "load_posterior",
    "DiagnosticsWarning",
    "SVO_CLASSES",
    "svo_class",
    "class_shares",
    # sequential
    "track",
    "track_windows",
    "TrackResult",
    # α(t) as a hidden Markov chain (track(..., update="hmm"))
    "AlphaGrid",
    "alpha_grid",
    "HMMKernel",
    "HMMPosterior",
    "forward_backward",
    "fit_rho",
    "fit_rho_tau",
    # batch
    "estimate_dataset",
    # learning
    "fit_reward",
    "FitResult",
    "marginal_log_likelihood",
    "TemporalAttention",
    # population
    "fit_population",
    "PopulationFit",
    # merge events and the validity of SVO for them
    "merges",
    "validate_merges",
    "ValidityReport",
]
