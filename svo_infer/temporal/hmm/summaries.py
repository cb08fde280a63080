"""Summaries of grid marginals: mean, sd, HDI (as an interval and as a set of intervals), modes."""

from __future__ import annotations

import numpy as np

from svo_infer.temporal.hmm.kernel import AlphaGrid

__all__ = ["summarise_marginals", "parse_hdi_set"]



# ---------------------------------------------------------------------------- summaries
def _intervals(sel: np.ndarray, pts: np.ndarray) -> list[tuple[float, float]]:
    out, i, G = [], 0, len(sel)
    while i < G:
        if sel[i]:
            j = i
            while j + 1 < G and sel[j + 1]:
                j += 1
            out.append((float(pts[i]), float(pts[j])))
            i = j + 1
        else:
            i += 1
    return out


def _modes(dens: np.ndarray, mass: np.ndarray, pts: np.ndarray, share: float):
    """Local maxima of a density on the grid and the mass of each one's basin (split at the
    lowest point between neighbouring maxima); those holding ≥ ``share``."""
    G = len(dens)
    left = np.r_[-np.inf, dens[:-1]]
    right = np.r_[dens[1:], -np.inf]
    peaks = np.flatnonzero((dens > left) & (dens >= right))
    if len(peaks) == 0:
        peaks = np.array([int(np.argmax(dens))])
    cuts = [0]
    for p, q in zip(peaks[:-1], peaks[1:], strict=True):
        cuts.append(int(p + np.argmin(dens[p : q + 1])))
    cuts.append(G)
    masses = np.array([mass[cuts[k] : cuts[k + 1]].sum() for k in range(len(peaks))])
    masses = masses / masses.sum()
    keep = masses >= share
    return pts[peaks[keep]], masses[keep]


def parse_hdi_set(text: str) -> list[tuple[float, float]]:
    """The intervals of an ``hdi_set`` string (``"[a, b] ∪ [c, d]"`` [rad]) as (low, high) pairs."""
    out = []
    for part in str(text).split("∪"):
        part = part.strip()
        if not (part.startswith("[") and part.endswith("]")):
            raise ValueError(f"parse_hdi_set: not an HDI set: {text!r}")
        a, b = (float(v) for v in part[1:-1].split(","))
        out.append((a, b))
    return out


def summarise_marginals(
    mass, grid: AlphaGrid, hdi_prob: float = 0.9, mode_share: float = 0.1
) -> dict:
    """Summaries of grid marginals.

    Parameters
    ----------
    mass : (R, G) probability masses on the grid.
    grid : AlphaGrid.
    hdi_prob : probability of the highest-density set (the smallest union of grid cells of
        highest density holding ≥ ``hdi_prob``; reported as intervals between grid points).
    mode_share : a mode is reported when its basin holds at least this share.

    Returns
    -------
    dict of (R,) arrays ``mean, sd, map`` [rad], ``hdi_low, hdi_high`` [rad] (the HDI set's
    outer envelope), ``hdi_set`` (str, e.g. ``"[-0.10, 0.32] ∪ [1.40, 1.85]"`` [rad]),
    ``hdi_n`` (number of intervals), ``n_modes``, ``modes`` (str ``"α (share); …"``), and
    ``mode_points`` / ``mode_masses`` (lists of arrays).
    """
    p = np.asarray(mass, np.float64)
    pts = grid.points.numpy()
    w = grid.weights.numpy()
    p = p / p.sum(-1, keepdims=True)
    dens = p / w
    mean = p @ pts
    sd = np.sqrt(np.clip(p @ pts**2 - mean**2, 0, None))
    out = {"mean": mean, "sd": sd, "map": pts[np.argmax(dens, -1)]}
    lows, highs, sets, nint, nm, mstr, mp, mm = [], [], [], [], [], [], [], []
    for i in range(len(p)):
        order = np.argsort(-dens[i], kind="stable")
        cum = np.cumsum(p[i][order])
        k = int(np.searchsorted(cum, hdi_prob - 1e-12)) + 1
        sel = np.zeros(len(pts), bool)
        sel[order[:k]] = True
        iv = _intervals(sel, pts)
        lows.append(iv[0][0])
        highs.append(iv[-1][1])
        sets.append(" ∪ ".join(f"[{a:.3f}, {b:.3f}]" for a, b in iv))
        nint.append(len(iv))
        mpts, mmass = _modes(dens[i], p[i], pts, mode_share)
        nm.append(len(mpts))
        mstr.append("; ".join(f"{a:.3f} ({s:.2f})" for a, s in zip(mpts, mmass, strict=True)))
        mp.append(mpts)
        mm.append(mmass)
    out.update(
        hdi_low=np.array(lows),
        hdi_high=np.array(highs),
        hdi_set=np.array(sets, dtype=object),
        hdi_n=np.array(nint),
        n_modes=np.array(nm),
        modes=np.array(mstr, dtype=object),
        mode_points=mp,
        mode_masses=mm,
    )
    return out
