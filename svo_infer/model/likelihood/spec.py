"""What a likelihood is: the rationality prior, LikelihoodSpec and the normalisation of entry-point arguments."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Literal

import torch

from svo_infer.model.constraints import ConstraintRule
from svo_infer.model.likelihood.constants import (
    _LOG2PI,
    ACTION_SETS,
    DEFAULT_DEGREE,
    INDEFINITE_RULES,
    LAPLACE_MODES,
    SCORINGS,
)
from svo_infer.model.likelihood.nuisance import NuisancePrior
from svo_infer.model.reward import RewardDerivatives, RewardModel

if TYPE_CHECKING:
    from svo_infer.model.likelihood.window import LaplaceLikelihood


# the option choices as types (validated at run time against LAPLACE_MODES, ACTION_SETS, SCORINGS
# and INDEFINITE_RULES)
LaplaceMode = Literal["optimum", "demo"]
ActionSet = Literal["both", "longitudinal", "lateral"]
Scoring = Literal["first-action", "window"]
IndefiniteRule = Literal["restrict", "floor"]


# ---------------------------------------------------------------------------- rationality
@dataclass(frozen=True)
class RationalityPrior:
    r"""Gamma(shape, rate) prior on the rationality β > 0 of ``R = β (R_0 + cos α R_i + sin α R_g)``.

    With the Laplace likelihood ``log P(u | α, β) = β Q(α) + (d/2) log β + ½ L(α) − (d/2) log 2π``
    (:class:`LikelihoodParts`) the β integral is closed form,

    .. math:: \log \int P(u|α,β)\,p(β)\,dβ = \log Γ(a + d/2) − \log Γ(a) + a \log b
              − (a + d/2) \log(b − Q(α)) + ½ L(α) − (d/2) \log 2π,

    and ``β | α, u ~ Gamma(a + d/2, b − Q(α))``. The default Gamma(2, 2) has mean 1 (the paper's
    fixed β) and a 95 % interval of about [0.12, 2.8]: weakly informative over a factor of ten
    in driver noise. ``β`` multiplies every weight, so it is the overall scale of the weight
    vector θ in polar form: α its direction in the (R_i, R_g) plane, β its length.
    """

    shape: float = 2.0
    rate: float = 2.0

    def __post_init__(self):
        if not (float(self.shape) > 0 and float(self.rate) > 0):
            raise ValueError(f"RationalityPrior: shape and rate must be > 0, found {self.shape}, {self.rate}")

    def marginal(self, data: torch.Tensor, logdet: torch.Tensor, dof: torch.Tensor) -> torch.Tensor:
        """β-marginal log-likelihood from the parts (broadcasting). The data term Q ≤ 0 by
        construction; an interpolant can overshoot above 0 next to a clipped support boundary, so
        it is clamped there (b − Q must stay > 0)."""
        data = data.clamp(max=0.0)
        a, b = float(self.shape), float(self.rate)
        ad = a + 0.5 * dof
        return (torch.lgamma(ad) - math.lgamma(a) + a * math.log(b) - ad * torch.log(b - data)
                + 0.5 * logdet - 0.5 * dof * _LOG2PI)

    def conditional(self, data: torch.Tensor, dof: torch.Tensor):
        """(shape, rate) of the Gamma law of β given α (through its data term Q(α) ≤ 0)."""
        return float(self.shape) + 0.5 * dof, float(self.rate) - data.clamp(max=0.0)

    def to_dict(self) -> dict:
        return {"shape": float(self.shape), "rate": float(self.rate)}


# ---------------------------------------------------------------------------- specification
NAMED_CONFIGURATIONS = ("default", "paper", "social")


@dataclass(frozen=True)
class LikelihoodSpec:
    """What a likelihood is, as one value that travels through every entry point.

    The defaults are the model in which α is the social angle and nothing else (docs/model.md,
    "SVO that means SVO"): the response reward, Laplace at the optimum, β inferred,
    first-action scoring with constrained actions censored, α restricted to where the MaxEnt law
    exists. :meth:`paper` is the paper's model, kept to reproduce its numbers.

    Parameters
    ----------
    reward : RewardModel, optional
        Feature weights and discount (default :meth:`RewardModel.response`: R_g is the braking
        the ego's plan imposes on its followers, keeping a gap to the car ahead is R_i). A reward
        read from a file (``RewardModel.load``) brings its own feature set.
    laplace : {"optimum", "demo"}
        Where log Z is Laplace-expanded (module docstring). The optimum (default) is the accurate
        one (against importance sampling on HighD windows, response reward, d = 28: ≤ 0.02 nats;
        the demo errs by up to 0.11 there and by up to 44 nats on merge windows, docs/model.md);
        it costs ≈ 2–3× the demo's likelihood build at the default degree.
    actions : {"both", "longitudinal", "lateral"}
        Which action entries are scored (one axis: its conditional law given the other).
    degree : int
        Starting Chebyshev degree of the per-window interpolants (:data:`DEFAULT_DEGREE`); each
        window is refined by doubling until its estimated error is ≤ :data:`INTERP_TOL` nats
        (up to :data:`MAX_DEGREE`; ``estimate`` warns where that fails).
    newton_steps : int
        Newton iterations of the optimum expansion.
    attention : TemporalAttention, optional
        Per-step weights w_t of the reward (``attention.step_weights(windows)``).
    rationality : RationalityPrior or None
        The prior of the rationality β (``R = β R_α``), inferred jointly with α (default
        :class:`RationalityPrior` Gamma(2, 2)): the α-likelihood is the β-marginal and
        posteriors carry β draws. None fixes β = 1 (the paper).
    scoring : {"first-action", "window"}
        ``"first-action"`` (default): drivers re-plan — the recorded action at a window's first
        step is the first action of a plan made there, scored by the first-action marginal of
        the window's Laplace Gaussian, so stride-1 windows along a track count every action
        exactly once (no overlap weights). ``"window"``: the likelihood of all of a window's
        actions (the paper; a single window's posterior then uses all its 14 steps).
    censor : ConstraintRule, None or "auto"
        Leave out of the likelihood the windows whose first recorded action sits at a physical
        or safety bound (:mod:`svo_infer.model.constraints`): their likelihood power is 0, they are
        counted in ``censored``. Needs ``scoring="first-action"`` (one action per window).
        ``"auto"`` (default): :class:`ConstraintRule` with first-action scoring, None with
        window scoring.
    indefinite : {"restrict", "floor"}
        What happens at α where −H(α) (at the demonstration, or at the optimum u*(α)) is not
        positive definite, i.e. where the MaxEnt law does not exist. ``"restrict"`` (default):
        such α have likelihood 0 (log-likelihood −inf); the window's support is restricted to
        where the law exists and reported (:meth:`WindowLikelihood.support_intervals`, the
        ``support_*`` summary columns). Only the exact grid sampler accepts restricted windows;
        HMC/NUTS refuse them. ``"floor"``: the first release's rule — a finite likelihood
        everywhere, from the smooth eigenvalue floor (:func:`eigenvalue_floor`) on every α of a
        window whose −H is not positive definite with margin somewhere (listed as
        ``regularised``).
    nuisance : NuisancePrior, None or "auto"
        The driver's own tastes in the speed-tracking term — desired speed and taste for
        progress — integrated out in closed form (:mod:`svo_infer.model.likelihood.nuisance`;
        default :class:`NuisancePrior`: σ_v = 3 m/s around the windows' ``desired_speed``,
        σ_κ = 0.5 around a weight multiplier of 1); one value per driver along a track.
        Posteriors carry their draws (``desired_speed``, ``progress``). None assumes them (the
        paper). Needs ``indefinite="restrict"`` and a reward with the ``speed`` feature;
        ``"auto"`` (default): :class:`NuisancePrior` where both hold, else None.

    Examples
    --------
    >>> spec = LikelihoodSpec(actions="longitudinal")          # the default model, one axis   # doctest: +SKIP
    >>> svo.estimate(wins, likelihood=spec, sampler="grid")                                 # doctest: +SKIP
    >>> svo.estimate(wins, likelihood=LikelihoodSpec.paper())  # the paper's model           # doctest: +SKIP
    """

    reward: RewardModel | None = None
    laplace: LaplaceMode = "optimum"
    actions: ActionSet = "both"
    degree: int = DEFAULT_DEGREE
    newton_steps: int = 20
    attention: object = None
    rationality: RationalityPrior | None = field(default_factory=lambda: RationalityPrior())
    scoring: Scoring = "first-action"
    censor: ConstraintRule | Literal["auto"] | None = "auto"
    indefinite: IndefiniteRule = "restrict"
    nuisance: NuisancePrior | Literal["auto"] | None = "auto"

    @classmethod
    def paper(cls, **changes) -> LikelihoodSpec:
        """The paper's model, kept to reproduce its numbers: the paper's reward (R_g the ego's own
        margins to frozen neighbours), the demonstration expansion, β = 1, whole-window scoring,
        no censoring, and the first release's eigenvalue floor where −H is indefinite. What it
        gets wrong is measured side by side in docs/model.md ("The default model and the paper's").
        ``changes`` override fields, e.g. ``reward=RewardModel.load(...)`` (its feature set is
        then the file's)."""
        kw = dict(reward=RewardModel.paper(), laplace="demo", rationality=None, scoring="window", censor=None,
                  indefinite="floor", nuisance=None)
        kw.update(changes)
        return cls(**kw)

    @classmethod
    def social(cls, **changes) -> LikelihoodSpec:
        """The default model, spelled out (docs/model.md, "SVO that means SVO"): the response reward
        (R_g: the braking the ego's plan imposes on followers; keeping a gap is R_i), the
        optimum expansion, the rationality β inferred (:class:`RationalityPrior` Gamma(2, 2)),
        first-action scoring (drivers re-plan), actions at a safety or physical bound censored
        (:class:`~svo_infer.model.constraints.ConstraintRule`), and α restricted to where the MaxEnt
        law exists. Equal to ``LikelihoodSpec()``; ``changes`` override fields (e.g.
        ``actions="longitudinal"``)."""
        return cls(**changes)

    @classmethod
    def named(cls, name: str, **changes) -> LikelihoodSpec:
        """A named configuration: ``"default"`` (the class defaults), ``"paper"`` or ``"social"``
        (the defaults spelled out, with the default reward even where ``changes`` name none)."""
        if name not in NAMED_CONFIGURATIONS:
            raise ValueError(f"LikelihoodSpec: unknown configuration {name!r}; known: {NAMED_CONFIGURATIONS}")
        return cls(**changes) if name == "default" else getattr(cls, name)(**changes)

    def __post_init__(self):
        if self.reward is None:
            object.__setattr__(self, "reward", RewardModel.response())
        if isinstance(self.censor, str):
            if self.censor != "auto":
                raise ValueError(f"censor must be a ConstraintRule, None or 'auto', found {self.censor!r}")
            object.__setattr__(self, "censor", ConstraintRule() if self.scoring == "first-action" else None)
        if not isinstance(self.reward, RewardModel):
            raise TypeError(f"LikelihoodSpec: reward must be a RewardModel, found {type(self.reward).__name__}")
        if self.laplace not in LAPLACE_MODES:
            raise ValueError(f"laplace must be one of {LAPLACE_MODES}, found {self.laplace!r}")
        if self.actions not in ACTION_SETS:
            raise ValueError(f"actions must be one of {tuple(ACTION_SETS)}, found {self.actions!r}")
        if self.scoring not in SCORINGS:
            raise ValueError(f"scoring must be one of {SCORINGS}, found {self.scoring!r}")
        if self.indefinite not in INDEFINITE_RULES:
            raise ValueError(f"indefinite must be one of {INDEFINITE_RULES}, found {self.indefinite!r}")
        if self.censor is not None and self.scoring != "first-action":
            raise ValueError("censor= leaves out single recorded actions: it needs scoring='first-action' (with "
                             "window scoring a censored step would sit inside other windows' plans)")
        if int(self.degree) < 4:
            raise ValueError(f"degree must be ≥ 4, found {self.degree}")
        if int(self.newton_steps) < 1:
            raise ValueError(f"newton_steps must be ≥ 1, found {self.newton_steps}")
        if isinstance(self.nuisance, str):
            if self.nuisance != "auto":
                raise ValueError(f"nuisance must be a NuisancePrior, None or 'auto', found {self.nuisance!r}")
            auto = self.indefinite == "restrict" and "speed" in self.reward.feature_names
            object.__setattr__(self, "nuisance", NuisancePrior() if auto else None)
        if self.nuisance is not None:
            if not isinstance(self.nuisance, NuisancePrior):
                raise TypeError(f"LikelihoodSpec: nuisance must be a NuisancePrior or None, found "
                                f"{type(self.nuisance).__name__}")
            if self.indefinite != "restrict":
                raise ValueError("LikelihoodSpec: nuisance= needs indefinite='restrict' (give nuisance=None with "
                                 "indefinite='floor')")
            if "speed" not in self.reward.feature_names:
                raise ValueError(f"LikelihoodSpec: nuisance= integrates the speed-tracking feature's desired speed "
                                 f"and weight, but the reward has no 'speed' feature (features "
                                 f"{list(self.reward.feature_names)}); give nuisance=None")
        if self.rationality is not None and not isinstance(self.rationality, RationalityPrior):
            raise TypeError(f"LikelihoodSpec: rationality must be a RationalityPrior or None, found "
                            f"{type(self.rationality).__name__}")

    def replace(self, **changes) -> LikelihoodSpec:
        """A copy with some fields changed (``dataclasses.replace``); changing ``scoring``
        without giving ``censor`` re-applies the ``"auto"`` censoring rule; a change to
        ``indefinite="floor"`` or to a reward without the ``speed`` feature, without giving
        ``nuisance``, drops the nuisance (which needs both)."""
        if "scoring" in changes and "censor" not in changes:
            changes["censor"] = "auto"
        if "nuisance" not in changes and self.nuisance is not None:
            rew = changes.get("reward") or self.reward
            if changes.get("indefinite", self.indefinite) != "restrict" or "speed" not in rew.feature_names:
                changes["nuisance"] = None
        return replace(self, **changes)

    def step_weights(self, windows):
        """(N, T) per-step weights of the attention, or None."""
        if self.attention is None:
            return None
        with torch.no_grad():
            return self.attention.step_weights(windows)

    def build(self, windows, low: float = -math.pi / 2, high: float = math.pi, step_weights=None,
              derivatives: RewardDerivatives | None = None) -> LaplaceLikelihood:
        """The :class:`LaplaceLikelihood` of these windows on [low, high] [rad]."""
        # imported here: window.py imports this module
        from svo_infer.model.likelihood.window import LaplaceLikelihood

        sw = step_weights if step_weights is not None else self.step_weights(windows)
        return LaplaceLikelihood(windows, self.reward, laplace=self.laplace, low=low, high=high,
                                 degree=self.degree, step_weights=sw, derivatives=derivatives,
                                 newton_steps=self.newton_steps, actions=self.actions,
                                 rationality=self.rationality, scoring=self.scoring, censor=self.censor,
                                 indefinite=self.indefinite, nuisance=self.nuisance)

    def to_dict(self) -> dict:
        """JSON-serialisable description (batch manifests, NetCDF attrs)."""
        return {"reward": self.reward.to_dict(), "laplace": self.laplace, "actions": self.actions,
                "degree": int(self.degree), "newton_steps": int(self.newton_steps),
                "attention": None if self.attention is None else self.attention.state_json(),
                "rationality": None if self.rationality is None else self.rationality.to_dict(),
                "scoring": self.scoring,
                "censor": None if self.censor is None else self.censor.to_dict(),
                "indefinite": self.indefinite,
                "nuisance": None if self.nuisance is None else self.nuisance.to_dict()}


def as_spec(likelihood=None, reward: RewardModel | None = None, where: str = "") -> LikelihoodSpec:
    """Normalise the ``likelihood=`` / ``reward=`` arguments of an entry point to a spec.

    ``likelihood`` None (defaults, with ``reward``) or a :class:`LikelihoodSpec`; giving a
    ``reward`` that differs from the spec's is an error.
    """
    pre = f"{where}: " if where else ""
    if likelihood is None:
        return LikelihoodSpec(reward=reward)
    if not isinstance(likelihood, LikelihoodSpec):
        raise TypeError(f"{pre}likelihood must be a LikelihoodSpec, found {type(likelihood).__name__}")
    if reward is not None and reward is not likelihood.reward:
        raise ValueError(f"{pre}give the reward either as reward= or inside likelihood=LikelihoodSpec(reward=...), "
                         f"not both")
    return likelihood
