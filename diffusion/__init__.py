"""SVO- and ego-plan-conditioned DDPM trajectory predictor (SocialTraj, Sec. III-D).

Consumes prediction clips (:class:`svo_infer.data.containers.Clips`) and per-clip posterior
draws of the SVO angle α from ``svo_infer``; ``svo_infer`` never imports this package.

Modules: :mod:`~diffusion.schedule` (cosine schedule; the DDPM, DDIM and DPM-Solver++ solvers),
:mod:`~diffusion.features` (agent-centric normalisation), :mod:`~diffusion.model`
(temporal U-Net with AdaLN), :mod:`~diffusion.train` (training, curriculum, checkpoints),
:mod:`~diffusion.predict` (K α draws × M samples, uncertainty split),
:mod:`~diffusion.evaluate` (metrics, baselines, ablations, tables, figure),
:mod:`~diffusion.toy` (a toy SVO-dependent clip generator), :mod:`~diffusion.regressor`
(the deterministic baseline), :mod:`~diffusion.recordings` (clips + whole-track posteriors
from any recording), :mod:`~diffusion.experiment` (the suite of "does SVO help prediction?"),
:mod:`~diffusion.cli`.

The reverse-diffusion solvers were called samplers in earlier releases (``SAMPLERS``,
``DDPMSampler``, ``DDIMSampler``, ``DPMSolverSampler``); those names still work, with a
DeprecationWarning (``svo_infer``'s samplers are its MCMC samplers).
"""

from . import cli
from ._deprecated import module_getattr
from .evaluate import (
    Evaluation,
    best_of_k,
    constant_acceleration,
    constant_velocity,
    energy_score,
    evaluate,
    full_metrics,
    kde_scores,
    min_ade,
    min_fde,
    plot_predictions,
    rmse_at,
    trajectory_metrics,
    write_report,
)
from .features import Features, as_alpha_draws, decode_future, encode, fit_stats
from .model import DiffusionConfig, TemporalUNet
from .predict import SOLVERS, Prediction, Predictor, predict, uncertainty_split
from .recordings import RecordingClips, clips_from_recordings
from .regressor import Regressor, RegressorResult, regress, train_regressor
from .schedule import (
    DDIMSolver,
    DDPMSolver,
    DPMSolver,
    NoiseSchedule,
    cosine_alpha_bar,
    timestep_grid,
)
from .toy import make_toy_clips, toy_posterior_draws
from .train import (
    TrainConfig,
    TrainResult,
    curriculum_steps,
    load_checkpoint,
    plot_training,
    save_checkpoint,
    train,
    validation_loss,
)

__all__ = [
    "NoiseSchedule",
    "cosine_alpha_bar",
    "DDPMSolver",
    "DDIMSolver",
    "DPMSolver",
    "timestep_grid",
    "SOLVERS",
    "Features",
    "fit_stats",
    "encode",
    "decode_future",
    "as_alpha_draws",
    "DiffusionConfig",
    "TemporalUNet",
    "TrainConfig",
    "TrainResult",
    "train",
    "curriculum_steps",
    "save_checkpoint",
    "load_checkpoint",
    "Predictor",
    "Prediction",
    "predict",
    "uncertainty_split",
    "Evaluation",
    "evaluate",
    "write_report",
    "plot_predictions",
    "min_ade",
    "min_fde",
    "best_of_k",
    "rmse_at",
    "trajectory_metrics",
    "constant_velocity",
    "constant_acceleration",
    "make_toy_clips",
    "toy_posterior_draws",
    "energy_score",
    "kde_scores",
    "full_metrics",
    "Regressor",
    "RegressorResult",
    "train_regressor",
    "regress",
    "RecordingClips",
    "clips_from_recordings",
    "plot_training",
    "validation_loss",
    "cli",
]

__getattr__ = module_getattr(
    "diffusion",
    {
        "SAMPLERS": ("SOLVERS", lambda: SOLVERS),
        "DDPMSampler": ("DDPMSolver", lambda: DDPMSolver),
        "DDIMSampler": ("DDIMSolver", lambda: DDIMSolver),
        "DPMSolverSampler": ("DPMSolver", lambda: DPMSolver),
    },
)
