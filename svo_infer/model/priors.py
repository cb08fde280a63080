"""The prior on the SVO angle: one default and one place that checks, expands and normalises.

Every entry point (``estimate``, ``track``, ``fit_reward``, ``marginal_log_likelihood``,
``estimate_dataset``) passes its ``prior=`` through :func:`as_prior`.
"""

from __future__ import annotations

import math

import torch

from svo_infer.model.distributions import TruncatedNormal

__all__ = ["default_prior", "as_prior"]


def default_prior() -> TruncatedNormal:
    """TN(μ=0, σ=π/4) on [−π/2, π] [rad] in float64 (DESIGN.md): it leaves out only the
    masochistic quadrant (π, 3π/2), so no plausible SVO sits at a boundary."""
    return TruncatedNormal(0.0, math.pi / 4, -math.pi / 2, math.pi)


def as_prior(prior: TruncatedNormal | None = None, n: int | None = None, *, scalar: bool = False,
             where: str = "") -> TruncatedNormal:
    """Check a prior on α and return it in float64.

    Parameters
    ----------
    prior : TruncatedNormal or None
        None gives :func:`default_prior`.
    n : int, optional
        Expand to batch shape (n,) (a scalar prior is broadcast; a batch prior must have n rows).
    scalar : bool
        Require one prior for every window (batch shape () or (1,)); returns a scalar prior.
    where : str
        The caller's name, for error messages.

    Raises
    ------
    TypeError : not a :class:`TruncatedNormal`.
    ValueError : empty support, a support longer than 2π, or a batch shape that does not fit.
    """
    pre = f"{where}: " if where else ""
    if prior is None:
        prior = default_prior()
    if not isinstance(prior, TruncatedNormal):
        raise TypeError(f"{pre}prior must be a svo_infer.TruncatedNormal, found {type(prior).__name__}")
    f64 = torch.float64
    loc, scale, low, high = (t.to(f64) for t in (prior.loc, prior.scale, prior.low, prior.high))
    width = high - low
    if (width <= 0).any():
        raise ValueError(f"{pre}prior support must have low < high, found low={float(low.min()):.4g}, "
                         f"high={float(high.max()):.4g}")
    if (width > 2 * math.pi + 1e-9).any():
        raise ValueError(f"{pre}prior support longer than 2π: [{float(low.min()):.4g}, {float(high.max()):.4g}] "
                         f"(α is an angle; any interval of length ≤ 2π is allowed)")
    batch = prior.batch_shape
    is_scalar = batch in (torch.Size([]), torch.Size([1]))
    if scalar:
        if not is_scalar:
            raise ValueError(f"{pre}the prior must be scalar (one for every window/vehicle), found batch "
                             f"shape {tuple(batch)}")
        return TruncatedNormal(*(t.reshape(()) for t in (loc, scale, low, high)))
    if n is None:
        return TruncatedNormal(loc, scale, low, high)
    if is_scalar:
        return TruncatedNormal(*(t.reshape(()).expand(n).clone() for t in (loc, scale, low, high)))
    if batch != torch.Size([n]):
        raise ValueError(f"{pre}prior batch shape {tuple(batch)} does not match {n} windows")
    return TruncatedNormal(loc, scale, low, high)
