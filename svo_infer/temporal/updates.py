"""Sequential update rules as objects, handed to :func:`~svo_infer.temporal.sequential.track`
(as Pyro's kernels are handed to ``MCMC``): each rule carries its own options, checked when it
is made, so that no option is silently ignored.

>>> track(tracks, [2, 1], update=HMM(rho=None, tau=0.0))          # doctest: +SKIP
>>> track(tracks, [2, 1], update=Forget(lam=0.9, mode="temper"), sampler="grid")  # doctest: +SKIP

The rules (the maths is in :mod:`svo_infer.temporal.sequential`):

- :class:`HMM` (default): α(t) a hidden Markov chain on an α grid, exact on that grid (no sampler).
- :class:`Exact`: the product of every window likelihood so far.
- :class:`Moment`: the paper's Algorithm 1 step 3 (moment-matched truncated-normal prior).
- :class:`Forget`: ``Exact``/``Moment`` with old evidence discounted by λ.
- :class:`Paper`: the paper's Algorithm 1 as published (``Moment`` counting every window in full,
  whole-window scoring).

The names ``"hmm"``, ``"exact"``, ``"moment"``, ``"forget"``, ``"paper"`` stand for the rules with
their defaults.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, fields
from typing import ClassVar, Literal

from svo_infer.temporal.hmm.prior import SwitchPrior

__all__ = [
    "UpdateRule",
    "HMM",
    "Exact",
    "Moment",
    "Forget",
    "Paper",
    "UPDATE_RULES",
    "OVERLAPS",
    "FORGET_MODES",
    "as_update",
    "rules_taking",
]

OVERLAPS = ("share", "count")
FORGET_MODES = ("temper", "inflate")
Overlap = Literal["share", "count"]


def _check_overlap(overlap, where):
    if overlap not in OVERLAPS:
        raise ValueError(f"{where}: overlap must be one of {OVERLAPS}, found {overlap!r}")


@dataclass(frozen=True)
class UpdateRule:
    """Base of the update rules: ``name`` (the table's ``update`` column), ``uses_sampler``
    (whether ``track``'s ``sampler`` applies), ``to_dict()`` (the options, for manifests)."""

    name: ClassVar[str] = ""
    uses_sampler: ClassVar[bool] = True

    def to_dict(self) -> dict:
        return {"update": self.name, **asdict(self)}


@dataclass(frozen=True)
class HMM(UpdateRule):
    """α(t) as a hidden Markov chain (:mod:`svo_infer.temporal.hmm`): exact filtering and smoothing
    on a ``grid_size``-point grid of the prior's support.

    rho : switch probability per step in [0, 1], or None to learn it from the data.
    tau : random-walk scale [rad/step] ≥ 0 (0: stay/switch only), or None to learn it with ρ
        (needs ``rho=None``).
    grid_size : α grid points G.
    mode_share : the mass a reported mode must hold, in (0, 1).
    rho_prior : how a learned ρ is found: a :class:`~svo_infer.temporal.hmm.prior.SwitchPrior`
        (default ``SwitchPrior(every=(10, 60), mass=0.9)``: a driver changes SVO about once per
        10–60 s, a Beta law on ρ once the step dt is known) under which ρ is integrated out
        (the table's ``rho`` is its posterior median, ``rho_low/rho_high`` its interval), or None
        for the maximum marginal likelihood ρ of earlier releases. Unused when ``rho`` is given.
    tastes : with the driver's tastes integrated out (the likelihood's ``nuisance``): ``"regime"``
        (needs ``tau = 0``) keeps one desired-speed and progress offset ν per regime — constant
        between switches, redrawn with α at a switch — integrated in closed form over the regime
        (:mod:`svo_infer.temporal.hmm.regimes`: exact change-point recursions, O(T²) per track);
        ``"step"`` integrates each step's ν separately (the release before: offsets that average
        out along a track, so the chain reads close to the tastes-assumed answer, often
        confidently wrong); ``"auto"`` (default): ``"regime"`` with ``tau = 0``, else ``"step"``.
        What each reads on simulated merges: docs/model.md, "Tastes in the HMM".
    """

    rho: float | None = None
    tau: float | None = 0.0
    grid_size: int = 192
    mode_share: float = 0.1
    rho_prior: SwitchPrior | None = SwitchPrior()
    tastes: Literal["auto", "regime", "step"] = "auto"

    name: ClassVar[str] = "hmm"
    uses_sampler: ClassVar[bool] = False

    @property
    def tastes_rule(self) -> str:
        """``"regime"`` or ``"step"``: what ``tastes`` resolves to."""
        if self.tastes != "auto":
            return self.tastes
        return "regime" if self.tau is not None and float(self.tau) == 0 else "step"


    def __post_init__(self):
        if self.rho is not None and not (math.isfinite(float(self.rho)) and 0.0 <= float(self.rho) <= 1.0):
            raise ValueError(f"HMM: rho must lie in [0, 1] or be None (learned), found {self.rho!r}")
        if self.tau is not None and not (math.isfinite(float(self.tau)) and float(self.tau) >= 0):
            raise ValueError(f"HMM: tau must be ≥ 0 [rad/step] or None (learned), found {self.tau!r}")
        if self.tau is None and self.rho is not None:
            raise ValueError("HMM: learning tau (tau=None) needs rho=None too (they are fitted jointly)")
        if int(self.grid_size) != self.grid_size or int(self.grid_size) < 8:
            raise ValueError(f"HMM: grid_size must be an integer ≥ 8, found {self.grid_size!r}")
        if not 0.0 < float(self.mode_share) < 1.0:
            raise ValueError(f"HMM: mode_share must lie in (0, 1), found {self.mode_share!r}")
        if self.tastes not in ("auto", "regime", "step"):
            raise ValueError("HMM: tastes must be 'auto', 'regime' (one ν per regime) or 'step' (per step), "
                             f"found {self.tastes!r}")
        if self.tastes == "regime" and (self.tau is None or float(self.tau) > 0):
            raise ValueError("HMM: tastes='regime' needs tau=0 (α and the tastes are constant between switches); "
                             "with a random walk use tastes='step'")
        if self.rho_prior is not None and not isinstance(self.rho_prior, SwitchPrior):
            raise ValueError("HMM: rho_prior must be a SwitchPrior (e.g. SwitchPrior(every=(10, 60), mass=0.9), "
                             f"times in seconds) or None (maximum likelihood), found {self.rho_prior!r}")


@dataclass(frozen=True)
class Exact(UpdateRule):
    """``p_k(α) ∝ p_0(α) Π_{j≤k} L_j(α)``. ``overlap``: ``"share"`` (each action counted once) or
    ``"count"`` (every window in full, the paper)."""

    overlap: Overlap = "share"
    name: ClassVar[str] = "exact"

    def __post_init__(self):
        _check_overlap(self.overlap, "Exact")


@dataclass(frozen=True)
class Moment(UpdateRule):
    """Moment matching: each step's posterior summarised by a truncated normal with its mean and
    variance, the next step's prior (the paper's Algorithm 1, step 3). ``overlap`` as in :class:`Exact`."""

    overlap: Overlap = "share"
    name: ClassVar[str] = "moment"

    def __post_init__(self):
        _check_overlap(self.overlap, "Moment")


@dataclass(frozen=True)
class Forget(UpdateRule):
    """Old evidence discounted by λ = ``lam`` ∈ (0, 1]: ``mode="temper"`` (exponential forgetting of
    the likelihood product, the initial prior kept) or ``"inflate"`` (moment matching with the
    carried variance × 1/λ). ``overlap`` as in :class:`Exact`."""

    lam: float = 0.9
    mode: Literal["temper", "inflate"] = "temper"
    overlap: Overlap = "share"
    name: ClassVar[str] = "forget"

    def __post_init__(self):
        try:
            lam = float(self.lam)
        except (TypeError, ValueError):
            raise ValueError(f"Forget: lam (λ) must be a number in (0, 1], found {self.lam!r}") from None
        if not (0.0 < lam <= 1.0) or not math.isfinite(lam):
            raise ValueError(f"Forget: lam (λ) must lie in (0, 1], found {self.lam!r}")
        if self.mode not in FORGET_MODES:
            raise ValueError(f"Forget: mode must be one of {FORGET_MODES}, found {self.mode!r}")
        _check_overlap(self.overlap, "Forget")


@dataclass(frozen=True)
class Paper(UpdateRule):
    """The paper's Algorithm 1 as published, for reproduction: :class:`Moment` with every window's
    likelihood counted in full and whole-window scoring (default likelihood ``LikelihoodSpec.paper()``)."""

    name: ClassVar[str] = "paper"


UPDATE_RULES: dict[str, type[UpdateRule]] = {
    "hmm": HMM,
    "forget": Forget,
    "exact": Exact,
    "moment": Moment,
    "paper": Paper,
}

# the flat keywords of the first releases and the rule option each one sets
_LEGACY = {
    "forget": ("lam", (Forget,)),
    "forget_mode": ("mode", (Forget,)),
    "overlap": ("overlap", (Exact, Moment, Forget)),
    "rho": ("rho", (HMM,)),
    "tau": ("tau", (HMM,)),
    "grid_size": ("grid_size", (HMM,)),
    "mode_share": ("mode_share", (HMM,)),
}


def rules_taking(option: str) -> tuple[str, ...]:
    """The names of the rules that a flat option of earlier releases (``forget``,
    ``forget_mode``, ``overlap``, ``rho``, ``tau``, ``grid_size``, ``mode_share``) applies to."""
    return tuple(rule.name for rule in _LEGACY[option][1])


def as_update(update, legacy: dict | None = None, where: str = "track") -> UpdateRule:
    """The rule object of ``update`` (a rule, a name, or None for :class:`HMM`), with the flat
    keywords of earlier releases (``forget, forget_mode, overlap, rho, tau, grid_size,
    mode_share``) folded in (deprecated). A keyword that does not apply to the rule raises."""
    if update is None:
        update = "hmm"
    if isinstance(update, str):
        if update not in UPDATE_RULES:
            raise ValueError(f"{where}: update must be one of {tuple(UPDATE_RULES)} or an update rule "
                             f"(HMM(), Exact(), ...), found {update!r}")
        cls, opts = UPDATE_RULES[update], {}
    elif isinstance(update, UpdateRule):
        cls, opts = type(update), {f.name: getattr(update, f.name) for f in fields(update)}
    else:
        raise ValueError(f"{where}: update must be a name or an update rule, found {update!r}")
    legacy = {k: v for k, v in (legacy or {}).items()}
    unknown = sorted(set(legacy) - set(_LEGACY))
    if unknown:
        raise TypeError(f"{where}: unexpected keyword argument(s) {unknown}")
    for key, value in legacy.items():
        field, rules = _LEGACY[key]
        if cls not in rules:
            raise ValueError(f"{where}: {key}= applies to {' / '.join(r.__name__ for r in rules)}, not to "
                             f"update={cls.__name__}(); pass it inside the rule, e.g. "
                             f"update={rules[0].__name__}({field}={value!r})")
        warnings.warn(f"{where}: {key}= is deprecated; pass update={cls.__name__}({field}={value!r})",
                      DeprecationWarning, stacklevel=3)
        opts[field] = value
    return cls(**opts)
