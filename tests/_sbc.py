"""Simulation-based calibration's rank check (Talts et al. 2018), shared by the SBC tests."""

from __future__ import annotations

import numpy as np
import scipy.stats


def rank_uniformity(draws, truth, n_bins: int = 10):
    """The χ² p-value and bin counts of the ranks of ``truth`` (R,) among posterior draws
    (S, ..., R) (flattened to (S', R)): uniform ranks when the posterior is calibrated."""
    truth = np.asarray(truth, dtype=np.float64)
    draws = np.asarray(draws).reshape(-1, truth.shape[-1])
    ranks = (draws < truth[None]).sum(0)
    counts = np.histogram(ranks, bins=n_bins, range=(0, draws.shape[0] + 1))[0]
    return scipy.stats.chisquare(counts).pvalue, counts
