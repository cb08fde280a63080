"""Posterior inference for α (and β) given a built likelihood: the exact 1-D/2-D posterior by
quadrature (``grid``), the batched HMC kernel (``hmc``), the Pyro model that NUTS runs
(``pyro_model``), the sampler configurations handed to :func:`estimate` (``samplers``: ``Grid``,
``HMC``, ``PaperHMC``, ``NUTS``), the :class:`Posterior` with its ArviZ diagnostics
(``posterior``), posterior predictive checks, the serial-dependence check and the sign check (``checks``) and the entry
point :func:`estimate` (``estimate``).

May import: :mod:`svo_infer.data`, :mod:`svo_infer.model`.
"""

from svo_infer.infer.checks import (
    PIT_HIGH,
    PIT_LOW,
    chi2_cdf,
    folded_summary,
    misfit,
    pit_values,
    serial_correlation,
    serial_temper,
    sign_unidentified,
)
from svo_infer.infer.estimate import (
    IdentifiabilityWarning,
    build_likelihood,
    default_prior,
    estimate,
)
from svo_infer.infer.grid import (
    grid_draws,
    grid_posterior,
    information,
)
from svo_infer.infer.hmc import (
    BatchedHMC,
    HMCResult,
    IndependenceProposal,
    quadrature_inverse_mass,
    warmup_windows,
)
from svo_infer.infer.posterior import (
    ESS_MIN,
    RHAT_MAX,
    SVO_CLASSES,
    DiagnosticsWarning,
    Posterior,
    class_shares,
    load_posterior,
    mcmc_diagnostics,
    svo_class,
)
from svo_infer.infer.pyro_model import (
    BoundedSVOPotential,
    SVOPotential,
    svo_model,
    svo_rational_model,
)
from svo_infer.infer.samplers import (
    HMC,
    NUTS,
    SAMPLERS,
    Grid,
    PaperHMC,
    Sampler,
    SamplerOutput,
    as_sampler,
    make_sampler,
)

__all__ = [
    "pit_values",
    "misfit",
    "chi2_cdf",
    "sign_unidentified",
    "folded_summary",
    "serial_correlation",
    "serial_temper",
    "PIT_LOW",
    "PIT_HIGH",
    "grid_posterior",
    "grid_draws",
    "information",
    "BatchedHMC",
    "HMCResult",
    "IndependenceProposal",
    "quadrature_inverse_mass",
    "warmup_windows",
    "svo_model",
    "svo_rational_model",
    "SVOPotential",
    "BoundedSVOPotential",
    "Posterior",
    "load_posterior",
    "RHAT_MAX",
    "ESS_MIN",
    "DiagnosticsWarning",
    "SVO_CLASSES",
    "svo_class",
    "class_shares",
    "mcmc_diagnostics",
    "Sampler",
    "Grid",
    "HMC",
    "PaperHMC",
    "NUTS",
    "SAMPLERS",
    "as_sampler",
    "make_sampler",
    "SamplerOutput",
    "estimate",
    "default_prior",
    "IdentifiabilityWarning",
    "build_likelihood",
]
