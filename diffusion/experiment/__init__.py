"""Does SVO help prediction? Train the model suite on two-interaction clips and evaluate it
on held-out scenes.

Data: :func:`svo_infer.sim.interaction_dataset` (the target's SVO posterior from its whole
track up to the origin, which contains an earlier meeting; known α and β), split 7:1:2 by
scene and target with :func:`svo_infer.split` (seed 7; never tuned).

Suite (one :func:`diffusion.train.train` each, validation loss on the validation split, early
stopping, the best EMA weights kept; the same size, schedule and optimiser):

========== ===================================================================
``post``    SVO from the posterior draws + ego plan + history (the full model)
``true``    SVO = the true α + plan + history (the oracle)
``nosvo``   no SVO + plan + history (the like-for-like control)
``vanilla`` no SVO, no plan (the paper's "vanilla DDPM")
``noplan``  SVO posterior draws, no plan
``reg``     deterministic regressor (:mod:`diffusion.regressor`), posterior-mean α + plan
========== ===================================================================

Modules: :mod:`~diffusion.experiment.suite` (data, split, training of a member),
:mod:`~diffusion.experiment.solvers` (the few-step solver comparison),
:mod:`~diffusion.experiment.report` (:func:`evaluate_suite` writes the tables (markdown +
CSV) and figures into the suite folder and returns them; :func:`claim` computes the claim's
figures from the main table). The study, its settings and its results:
``experiments/svo_helps_prediction/``.
"""

from __future__ import annotations

from .._deprecated import module_getattr
from . import solvers as _solvers
from .report import _figures, _md, claim, epistemic_by_sd, evaluate_suite  # noqa: F401
from .solvers import FAST_SOLVERS, solver_comparison, solver_configs, solver_label
from .suite import (  # noqa: F401 (private names kept importable from here)
    SIZES,
    SPLIT_SEED,
    VARIANTS,
    _alpha,
    _load_reg,
    load_data,
    scene_subset,
    train_variant,
)

__all__ = [
    "SIZES",
    "VARIANTS",
    "SPLIT_SEED",
    "load_data",
    "train_variant",
    "evaluate_suite",
    "claim",
    "epistemic_by_sd",
    "scene_subset",
    "solver_label",
    "solver_configs",
    "solver_comparison",
    "FAST_SOLVERS",
]

__getattr__ = module_getattr(
    "diffusion.experiment",
    {
        old: (new, lambda new=new: getattr(_solvers, new))
        for old, new in {
            "FAST_SAMPLERS": "FAST_SOLVERS",
            "sampler_label": "solver_label",
            "sampler_configs": "solver_configs",
            "sampler_comparison": "solver_comparison",
        }.items()
    },
)
