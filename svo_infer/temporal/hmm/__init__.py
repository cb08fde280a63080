r"""SVO that changes over time: α_t as a hidden Markov chain on a grid.

State. α_t takes values on G points ``α_1 < … < α_G`` of the prior's support (a uniform grid
with trapezoid cell weights ``w_g`` [rad]); the prior masses are ``π_g ∝ p_0(α_g) w_g``.
Densities [1/rad] are masses divided by ``w_g``.

Transition kernel (one ρ, τ per dataset), from step t to t + 1::

    T = (1 − ρ) K_τ + ρ 1 πᵀ

"stay/switch": with probability ρ the driver draws a fresh α from the prior, otherwise keeps it
(``K_0 = I``, O(G) per step); with ``τ > 0`` the kept α also moves by a random walk of scale
τ [rad/step], reflected at the support's ends (``K_τ`` a banded Gaussian kernel on the grid,
rows normalised with the cell weights). A gap of n steps between two scored actions (windows
with stride > 1, or dropped windows) uses ``T^n``; for τ = 0 it is closed form,
``ρ_n = 1 − (1 − ρ)^n``.

Emissions. The per-step log-likelihood of each recorded action given α (the first-action
scoring of :class:`~svo_infer.model.likelihood.LikelihoodSpec`): with the parts
``Q(α), L(α), dof`` of step t,
``log e_t(α, β) = β Q_t(α) + (dof/2) log β + ½ L_t(α) − (dof/2) log 2π``.

Inference. Scaled forward filtering and backward smoothing (Rabiner's scaling: every message
normalised, the log normalisers summed — exact, no underflow), batched over tracks, tracks of
different lengths padded at the end with zero log-emission (a neutral step). The track's log
marginal likelihood is the sum of the log normalisers; :func:`discrete_hmm_log_likelihood`
computes it with Pyro's :class:`pyro.distributions.DiscreteHMM` (tests check both agree to
1e-8). A learned ρ is by default integrated out under a Beta prior stated in seconds
(:class:`SwitchPrior`, "a driver changes SVO about once per 10–60 s"; :mod:`svo_infer.temporal.hmm.prior`);
without a prior it is the maximum of the summed log marginal likelihood over tracks
(:func:`fit_rho`: a bounded 1-D search, :func:`scipy.optimize.minimize_scalar` on logit ρ) — which
on one track without a visible switch goes to its lower bound (1e-6).

Rationality β. With a :class:`~svo_infer.model.likelihood.RationalityPrior` β is one per track,
shared by its steps. It is integrated by an outer quadrature: a two-stage trapezoid rule in
``log β`` (stage 1 over the Gamma prior's 1e-6…1 − 1e-6 quantiles; stage 2 re-grids the
region within 30 nats of the maximum of each track's β posterior). Per β node an HMM pass
gives the log marginal likelihood and the filtered/smoothed marginals; they are combined with
the posterior weights over β (for filtering at step t, the weights given the actions up to t).
Exact up to the β quadrature.

The driver's tastes. With the tastes integrated out (the likelihood's ``nuisance``) the default
(τ = 0) keeps one desired-speed and progress offset per regime, redrawn with α at a switch, and
solves the chain by exact change-point recursions over segments
(:mod:`svo_infer.temporal.hmm.regimes`, ``HMM(tastes="regime")``); ``tastes="step"`` integrates
each step's offsets in its emission.
"""

from svo_infer.temporal.hmm.filtering import (
    HMMPosterior,
    beta_forward_backward,
    discrete_hmm_log_likelihood,
    forward_backward,
)
from svo_infer.temporal.hmm.fitting import TAU_CANDIDATES, fit_rho, fit_rho_tau
from svo_infer.temporal.hmm.kernel import AlphaGrid, HMMKernel, alpha_grid, sample_paths
from svo_infer.temporal.hmm.prior import SwitchPrior, integrate_rho
from svo_infer.temporal.hmm.summaries import parse_hdi_set, summarise_marginals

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
    "integrate_rho",
]
