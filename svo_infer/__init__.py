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

from .attention import TemporalAttention
from .batch import estimate_dataset
from .data import (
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
from .distributions import TruncatedNormal, fit_truncated_normal
from .inference import IdentifiabilityWarning, default_prior, estimate
from .learn import FitResult, fit_reward, marginal_log_likelihood
from .likelihood import ChebyshevLogLik, LaplaceLikelihood
from .population import PopulationFit, fit_population
from .posterior import DiagnosticsWarning, Posterior, load_posterior
from .reward import FEATURES, RewardModel
from .sequential import track, track_windows

__version__ = "0.1.0"


def sample_data_path(name: str = "") -> str:
    """Path of a bundled sample file, e.g. ``sample_data_path("merge/ngsim_merge.txt")``."""
    from pathlib import Path

    path = Path(__file__).parent / "sample_data" / name
    if not path.exists():
        raise FileNotFoundError(f"no bundled sample {name!r} (have: merge/, highd/)")
    return str(path)

__all__ = [
    "Clips",
    "DataError",
    "Windows",
    "assign_neighbours",
    "clips",
    "describe",
    "read_csp_mat",
    "read_highd",
    "read_ngsim",
    "read_tracks",
    "resample",
    "split",
    "windows",
    "TruncatedNormal",
    "fit_truncated_normal",
    "estimate",
    "default_prior",
    "IdentifiabilityWarning",
    "DiagnosticsWarning",
    "LaplaceLikelihood",
    "ChebyshevLogLik",
    "Posterior",
    "load_posterior",
    "RewardModel",
    "FEATURES",
    "track",
    "track_windows",
    "estimate_dataset",
    "fit_reward",
    "FitResult",
    "marginal_log_likelihood",
    "TemporalAttention",
    "fit_population",
    "PopulationFit",
]
