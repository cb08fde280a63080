"""The SVO posterior: draws per window, summaries, ArviZ InferenceData, NetCDF round trip."""

from __future__ import annotations

import json
import math
import warnings
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:  # pragma: no cover
    import arviz as az

__all__ = [
    "Posterior",
    "load_posterior",
    "RHAT_MAX",
    "ESS_MIN",
    "DiagnosticsWarning",
    "SVO_CLASSES",
    "svo_class",
    "class_shares",
    "mcmc_diagnostics",
]

RHAT_MAX = 1.01  # windows above are flagged
ESS_MIN = 100.0  # windows with bulk or tail ESS below are flagged


#: SVO classes by the angle α [rad]: (name, lower bound, upper bound), half-open [low, high).
SVO_CLASSES = (
    ("competitive", -math.inf, -math.pi / 8),
    ("individualistic", -math.pi / 8, math.pi / 8),
    ("prosocial", math.pi / 8, 3 * math.pi / 8),
    ("altruistic", 3 * math.pi / 8, 5 * math.pi / 8),
    ("martyr-like", 5 * math.pi / 8, math.inf),
)


def svo_class(alpha) -> np.ndarray:
    """SVO class name of each angle.

    Parameters
    ----------
    alpha : array_like of float
        SVO angles [rad], any shape.

    Returns
    -------
    ndarray of object (str), same shape: the :data:`SVO_CLASSES` name whose half-open
    interval [low, high) holds each angle.
    """
    a = np.asarray(alpha, dtype=np.float64)
    edges = np.array([c[2] for c in SVO_CLASSES[:-1]])
    names = np.array([c[0] for c in SVO_CLASSES], dtype=object)
    return names[np.searchsorted(edges, a, side="right")]


def class_shares(alpha) -> pd.Series:
    """Share of angles per SVO class.

    Parameters
    ----------
    alpha : array_like of float
        SVO angles [rad] (e.g. the posterior means of a batch's windows).

    Returns
    -------
    Series indexed by all five :data:`SVO_CLASSES` names, in order, summing to 1.
    """
    cls = pd.Series(svo_class(np.ravel(alpha)))
    names = [c[0] for c in SVO_CLASSES]
    return cls.value_counts(normalize=True).reindex(names, fill_value=0.0)


class DiagnosticsWarning(UserWarning):
    """Divergences, high R-hat or low ESS on some windows."""


def _bfmi(energy: np.ndarray) -> np.ndarray:
    """E-BFMI per chain and window from energies (C, S, N)."""
    num = np.square(np.diff(energy, axis=1)).mean(axis=1)
    den = energy.var(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return num / den


class Posterior:
    """Posterior draws of the SVO angle α [rad] for N windows.

    Attributes
    ----------
    draws : (chains, draws, N) ndarray [rad]
    meta : DataFrame, one row per window (recording, vehicle_id, start_frame, end_frame, t_end)
    sample_stats : dict name → (chains, draws, N) ndarray (accept_prob, diverging, energy,
        step_size, n_steps; for "grid" only what applies)
    prior_draws : (1, draws, N) ndarray, draws from the prior
    prior_params : dict loc, scale, low, high → (N,) ndarray
    method : "hmc" | "nuts" | "grid"
    exact_moments : optional (mean, sd) (N,) arrays from quadrature (grid)
    extra : dict of per-window diagnostics arrays (e.g. regularised, interp_error)
    grid : optional (points (N, G) [rad], density (N, G)) of the exact posterior (grid method)
    variables : dict name → (chains, draws, N) draws of further posterior variables, e.g.
        ``beta`` (the rationality, with ``LikelihoodSpec(rationality=...)``); α is the marginal
        that tables and plots show, the others are summarised beside it (``beta_mean`` …)
    """

    def __init__(
        self,
        draws,
        meta,
        sample_stats=None,
        prior_draws=None,
        prior_params=None,
        method="hmc",
        exact_moments=None,
        extra=None,
        attrs=None,
        grid=None,
        variables=None,
    ):
        self.draws = np.asarray(draws, dtype=np.float64)
        if self.draws.ndim != 3:
            raise ValueError(f"draws must be (chains, draws, N), found {self.draws.shape}")
        self.meta = meta.reset_index(drop=True)
        if len(self.meta) != self.draws.shape[2]:
            raise ValueError(f"meta has {len(self.meta)} rows for {self.draws.shape[2]} windows")
        self.sample_stats = {k: np.asarray(v) for k, v in (sample_stats or {}).items()}
        self.prior_draws = None if prior_draws is None else np.asarray(prior_draws)
        self.prior_params = {
            k: np.asarray(v, dtype=np.float64) for k, v in (prior_params or {}).items()
        }
        self.method = method
        self.exact_moments = exact_moments
        self.extra = {k: np.asarray(v) for k, v in (extra or {}).items()}
        self.attrs = dict(attrs or {})
        self.grid = grid
        self.variables = {k: np.asarray(v, dtype=np.float64) for k, v in (variables or {}).items()}
        for k, v in self.variables.items():
            if v.shape != self.draws.shape:
                raise ValueError(f"variable {k!r} has shape {v.shape}, the draws of α {self.draws.shape}")

    # ------------------------------------------------------------------ basics
    def __len__(self):
        return self.draws.shape[2]

    @property
    def num_chains(self) -> int:
        return self.draws.shape[0]

    @property
    def num_draws(self) -> int:
        return self.draws.shape[1]

    def __getitem__(self, idx):
        if isinstance(idx, (int, np.integer)):
            idx = slice(int(idx) % len(self), int(idx) % len(self) + 1)
        sel = np.arange(len(self))[idx]
        em = None
        if self.exact_moments is not None:
            em = tuple(np.asarray(m)[sel] for m in self.exact_moments)
        return Posterior(
            self.draws[..., sel],
            self.meta.iloc[sel],
            {k: v[..., sel] for k, v in self.sample_stats.items()},
            None if self.prior_draws is None else self.prior_draws[..., sel],
            {k: v[sel] for k, v in self.prior_params.items()},
            self.method,
            em,
            {k: v[sel] for k, v in self.extra.items()},
            self.attrs,
            None if self.grid is None else (self.grid[0][sel], self.grid[1][sel]),
            {k: v[..., sel] for k, v in self.variables.items()},
        )

    @property
    def mean(self) -> np.ndarray:
        """Posterior mean per window (N,) [rad] (quadrature for grid, else the draws')."""
        if self.exact_moments is not None:
            return np.asarray(self.exact_moments[0])
        return self.draws.mean(axis=(0, 1))

    @property
    def sd(self) -> np.ndarray:
        """Posterior standard deviation per window (N,) [rad]."""
        if self.exact_moments is not None:
            return np.asarray(self.exact_moments[1])
        return self.draws.std(axis=(0, 1), ddof=1)

    def hdi(self, prob: float = 0.9) -> np.ndarray:
        """Highest-density interval (N, 2) [rad] of the draws."""
        if not 0 < prob < 1:
            raise ValueError(f"hdi prob must be in (0, 1), found {prob}")
        return _hdi(self.draws.reshape(-1, len(self)), prob)

    # ------------------------------------------------------------------ ArviZ
    @cached_property
    def idata(self) -> az.InferenceData:
        """ArviZ InferenceData: posterior, sample_stats, prior, constant_data."""
        import arviz as az  # ArviZ (and its plotting stack) is imported only when needed
        import xarray as xr

        coords = {"window": np.arange(len(self))}
        dims = {"alpha": ["window"], **{k: ["window"] for k in self.variables}}
        stats = {}
        for k, v in self.sample_stats.items():
            stats[k] = v
            dims[k] = ["window"]
        const = {}
        for col in self.meta.columns:
            vals = self.meta[col].to_numpy()
            const[col] = vals.astype(str) if vals.dtype == object else vals
            dims[col] = ["window"]
        for k, v in self.prior_params.items():
            const[f"prior_{k}"] = v
            dims[f"prior_{k}"] = ["window"]
        kwargs = dict(
            posterior={"alpha": self.draws, **self.variables}, coords=coords, dims=dims,
            constant_data=const,
        )
        if stats:
            kwargs["sample_stats"] = stats
        if self.prior_draws is not None:
            kwargs["prior"] = {"alpha": self.prior_draws}
        idata = az.from_dict(**kwargs)
        idata.posterior.attrs.update(
            {"method": self.method, **{k: str(v) for k, v in self.attrs.items()}}
        )
        # the attrs with their types and the meta columns, for load_posterior
        idata.posterior.attrs[_STORE_ATTR] = json.dumps(
            {
                "version": 1,
                "attrs": self.attrs,
                "meta_columns": [str(c) for c in self.meta.columns],
            },
            default=_json_default,
        )
        for k, v in self.extra.items():
            idata.constant_data[f"diag_{k}"] = xr.DataArray(v, dims=["window"])
        if self.exact_moments is not None:
            idata.constant_data["exact_mean"] = xr.DataArray(
                np.asarray(self.exact_moments[0]), dims=["window"]
            )
            idata.constant_data["exact_sd"] = xr.DataArray(
                np.asarray(self.exact_moments[1]), dims=["window"]
            )
        if self.grid is not None:  # the exact posterior: points [rad] and density per window
            for name, v in zip(("grid_alpha", "grid_density"), self.grid, strict=True):
                idata.constant_data[name] = xr.DataArray(
                    np.asarray(v), dims=["window", "grid_point"]
                )
        return idata

    @cached_property
    def _diagnostics(self) -> pd.DataFrame:
        out = pd.DataFrame(index=np.arange(len(self)))
        if self.num_chains * self.num_draws >= 8 and self.num_draws >= 4:
            # ArviZ's rank-normalised split R-hat, bulk/tail ESS and MCSE of the mean, vectorised
            # over windows (ArviZ loops over them in Python: ~3 ms per window)
            for k, v in mcmc_diagnostics(self.draws).items():
                out[k] = v
        else:
            for c in ("r_hat", "ess_bulk", "ess_tail", "mcse_mean"):
                out[c] = np.nan
        div = self.sample_stats.get("diverging")
        out["divergences"] = 0 if div is None else div.sum(axis=(0, 1)).astype(int)
        energy = self.sample_stats.get("energy")
        out["bfmi_min"] = np.nan if energy is None else np.nanmin(_bfmi(energy), axis=0)
        return out

    def summary(self, hdi_prob: float = 0.9) -> pd.DataFrame:
        """One row per window: ids, mean, sd, HDI [rad], degrees, r_hat, ess, mcse, divergences."""
        df = self.meta.copy()
        df["mean"] = self.mean
        df["sd"] = self.sd
        h = self.hdi(hdi_prob)
        df["hdi_low"], df["hdi_high"] = h[:, 0], h[:, 1]
        df["mean_deg"] = np.degrees(df["mean"])
        df["hdi_low_deg"], df["hdi_high_deg"] = np.degrees(h[:, 0]), np.degrees(h[:, 1])
        df = pd.concat([df, self._diagnostics.reset_index(drop=True)], axis=1)
        for k in ("kl_prior", "kl_normaliser", "kl_data", "censored", "support_excluded", "support_low",
                  "support_high", "pit", "misfit", "pit_mixed", "misfit_mixed", "sign_unidentified"):
            # information report [nats]; censoring; where the MaxEnt law exists; posterior predictive
            # PITs and the sign check (svo_infer.infer.checks)
            if k in self.extra:
                df[k] = self.extra[k]
        if "sign_unidentified" in self.extra:  # |α|, what the data say where the sign is not identified
            from svo_infer.infer.checks import folded_summary

            for k, v in folded_summary(self.draws, hdi_prob).items():
                df[k] = v
        for k, v in self.variables.items():  # e.g. beta_mean, beta_sd, beta_hdi_low, beta_hdi_high
            flat = v.reshape(-1, len(self))
            df[f"{k}_mean"] = flat.mean(0)
            df[f"{k}_sd"] = flat.std(0, ddof=1) if flat.shape[0] > 1 else np.nan
            hv = _hdi(flat, hdi_prob)
            df[f"{k}_hdi_low"], df[f"{k}_hdi_high"] = hv[:, 0], hv[:, 1]
        df["method"] = self.method
        return df

    def flagged(self) -> dict:
        """Windows failing diagnostics: {'divergences': [...], 'r_hat': [...], 'ess': [...]}."""
        d = self._diagnostics
        return {
            "divergences": np.flatnonzero(d["divergences"].to_numpy() > 0).tolist(),
            "r_hat": np.flatnonzero(d["r_hat"].to_numpy() > RHAT_MAX).tolist(),
            "ess": np.flatnonzero(
                np.minimum(d["ess_bulk"], d["ess_tail"]).to_numpy() < ESS_MIN
            ).tolist(),
        }

    def warn_if_problems(self, labels=None):
        """Emit a DiagnosticsWarning naming the windows that fail a diagnostic."""
        labels = labels if labels is not None else [str(i) for i in range(len(self))]
        msgs = []
        for what, idx in self.flagged().items():
            if idx:
                names = ", ".join(labels[i] for i in idx[:8]) + (" ..." if len(idx) > 8 else "")
                rule = {
                    "divergences": "divergent transitions",
                    "r_hat": f"R-hat > {RHAT_MAX}",
                    "ess": f"ESS < {ESS_MIN:g}",
                }[what]
                msgs.append(f"{len(idx)} window(s) with {rule}: {names}")
        if msgs:
            warnings.warn("; ".join(msgs), DiagnosticsWarning, stacklevel=3)

    # ------------------------------------------------------------------ I/O
    def to_netcdf(self, path) -> None:
        """Write the InferenceData to NetCDF (readable by ``arviz.from_netcdf``).

        Everything :func:`load_posterior` needs to rebuild this object is in it: the draws,
        sample_stats, prior draws and parameters (``constant_data.prior_*``), the meta columns,
        the ``extra`` diagnostics (``constant_data.diag_*``), the exact moments
        (``exact_mean``, ``exact_sd``), the grid of the exact posterior (``grid_alpha`` [rad],
        ``grid_density``, dims (window, grid_point)) and the attrs (JSON in the posterior
        group's ``svo_infer`` attribute; each attr also as a string attribute of its own).
        """
        self.idata.to_netcdf(str(path))


# ---------------------------------------------------------------------------- MCMC diagnostics
def _z_scale(x: np.ndarray) -> np.ndarray:
    """ArviZ's ``_z_scale`` per window: x (M, n, N) → normal scores of the average ranks over
    all M·n values of each window (Blom offset 3/8)."""
    from scipy import stats
    from scipy.special import ndtri

    M, n, N = x.shape
    r = stats.rankdata(x.reshape(M * n, N), method="average", axis=0)
    size = M * n
    return ndtri((r - 3 / 8) / (size - 2 * (3 / 8) + 1)).reshape(M, n, N)  # = stats.norm.ppf


def _split(x: np.ndarray) -> np.ndarray:
    """ArviZ's ``_split_chains``: (C, S, N) → (2C, S // 2, N), first and last halves."""
    half = x.shape[1] // 2
    return np.concatenate([x[:, :half], x[:, x.shape[1] - half:]], 0)


def _rhat_vec(x: np.ndarray) -> np.ndarray:
    """ArviZ's ``_rhat`` per window for x (M, n, N)."""
    n = x.shape[1]
    between = n * np.var(x.mean(1), axis=0, ddof=1)
    within = np.var(x, axis=1, ddof=1).mean(0)
    return np.sqrt((between / within + n - 1) / n)


def _autocov(x: np.ndarray) -> np.ndarray:
    """ArviZ's ``autocov`` along the draw axis of x (M, n, N)."""
    from scipy.fft import next_fast_len

    n = x.shape[1]
    m = next_fast_len(2 * n)
    x = x - x.mean(1, keepdims=True)
    f = np.fft.rfft(x, n=m, axis=1)
    f *= np.conjugate(f)
    return np.fft.irfft(f, n=m, axis=1)[:, :n] / n


def _ess_vec(x: np.ndarray) -> np.ndarray:
    """ArviZ's ``_ess`` (Geyer's initial positive and monotone sequences) per window, x (M, n, N)."""
    x = np.asarray(x, dtype=float)
    M, n, N = x.shape
    acov = _autocov(x)
    mean_var = acov[:, 0].mean(0) * n / (n - 1.0)
    var_plus = mean_var * (n - 1.0) / n
    if M > 1:
        var_plus = var_plus + np.var(x.mean(1), axis=0, ddof=1)
    acm = acov.mean(0)  # (n, N) chain-averaged autocovariance
    rho = np.zeros((n, N))
    rho[0] = 1.0
    even = np.ones(N)
    odd = 1.0 - (mean_var - acm[1]) / var_plus
    rho[1] = odd
    t = np.ones(N, dtype=np.int64)
    active = (t < n - 3) & (even + odd > 0.0)
    tt = 1
    while active.any():  # every active window is at the same t
        e_new = 1.0 - (mean_var - acm[tt + 1]) / var_plus
        o_new = 1.0 - (mean_var - acm[tt + 2]) / var_plus
        even = np.where(active, e_new, even)
        odd = np.where(active, o_new, odd)
        keep = active & (e_new + o_new >= 0)
        rho[tt + 1] = np.where(keep, e_new, rho[tt + 1])
        rho[tt + 2] = np.where(keep, o_new, rho[tt + 2])
        t = np.where(active, t + 2, t)
        tt += 2
        active = active & (t < n - 3) & (even + odd > 0.0)
    max_t = t - 2
    cols = np.arange(N)
    pos = even > 0
    rho[(max_t + 1)[pos], cols[pos]] = even[pos]
    tt = 1
    while True:  # Geyer's initial monotone sequence, per window up to its max_t
        active = tt <= max_t - 2
        if not active.any():
            break
        bigger = active & (rho[tt + 1] + rho[tt + 2] > rho[tt - 1] + rho[tt])
        avg = (rho[tt - 1] + rho[tt]) / 2.0
        rho[tt + 1] = np.where(bigger, avg, rho[tt + 1])
        rho[tt + 2] = np.where(bigger, rho[tt + 1], rho[tt + 2])
        tt += 2
    lag = np.arange(n)[:, None]
    ess = M * n
    tau = -1.0 + 2.0 * (rho * (lag <= max_t)).sum(0) + (rho * (lag == max_t + 1)).sum(0)
    tau = np.maximum(tau, 1 / np.log10(ess))
    out = ess / tau
    out[np.isnan(rho).any(0)] = np.nan
    const = (x.max((0, 1)) - x.min((0, 1))) < np.finfo(float).resolution
    out[const] = x.shape[0] * x.shape[1]
    return out


def _quantile_type7(x: np.ndarray, p: float) -> np.ndarray:
    """ArviZ's ``quantile`` (``mquantiles``, alphap = betap = 1) of x (S, N) per column."""
    xs = np.sort(x, axis=0)
    n = xs.shape[0]
    m = 1.0 + p * (1.0 - 1.0 - 1.0)
    aleph = n * p + m
    k = int(np.floor(np.clip(aleph, 1, n - 1)))
    gamma = float(np.clip(aleph - k, 0, 1))
    return (1.0 - gamma) * xs[k - 1] + gamma * xs[k]


def mcmc_diagnostics(draws: np.ndarray) -> dict:
    """R-hat (rank-normalised split, the max of bulk and folded), bulk and tail ESS and the
    MCSE of the mean per window, vectorised over windows — the values of ArviZ's ``rhat``,
    ``ess(method="bulk" | "tail")`` and ``mcse(method="mean")`` (same formulas, to round-off).

    Parameters
    ----------
    draws : (chains, draws, N) ndarray

    Returns
    -------
    dict of (N,) arrays: ``r_hat``, ``ess_bulk``, ``ess_tail``, ``mcse_mean``; NaN for
    windows with a NaN draw (and R-hat NaN with fewer than 2 chains, as ArviZ).
    """
    with np.errstate(divide="ignore", invalid="ignore"):  # constant windows: ArviZ's values, silently
        return _mcmc_diagnostics(np.asarray(draws, dtype=float))


def _mcmc_diagnostics(x: np.ndarray) -> dict:
    C, S, N = x.shape
    bad = np.isnan(x).any((0, 1))
    x = np.where(bad[None, None], 0.0, x)
    sp = _split(x)
    if C >= 2 and S >= 4:
        bulk = _rhat_vec(_z_scale(sp))
        med = np.median(sp.reshape(-1, N), axis=0)
        tail = _rhat_vec(_z_scale(np.abs(sp - med)))
        r_hat = np.maximum(bulk, tail)
    else:
        r_hat = np.full(N, np.nan)
    ess_bulk = _ess_vec(_z_scale(sp))
    flat = x.reshape(-1, N)
    ess_q = []
    for p in (0.05, 0.95):
        q = _quantile_type7(flat, p)
        ess_q.append(_ess_vec(_split((x <= q).astype(float))))
    ess_tail = np.minimum(*ess_q)
    mcse = np.std(flat, axis=0, ddof=1) / np.sqrt(_ess_vec(sp))
    out = {"r_hat": r_hat, "ess_bulk": ess_bulk, "ess_tail": ess_tail, "mcse_mean": mcse}
    for v in out.values():
        v[bad] = np.nan
    return out


_STORE_ATTR = "svo_infer"  # posterior-group attribute: JSON of attrs and meta columns
_META_COLUMNS = ("recording", "vehicle_id", "start_frame", "end_frame", "t_end")


def _hdi(flat: np.ndarray, prob: float) -> np.ndarray:
    """Shortest interval (N, 2) holding ``prob`` of the draws flat (S, N)."""
    flat = np.sort(flat, axis=0)
    n = flat.shape[0]
    k = min(max(int(math.floor(prob * n)), 1), n - 1)
    widths = flat[k:] - flat[: n - k]
    j = np.argmin(widths, axis=0)
    cols = np.arange(flat.shape[1])
    return np.stack([flat[j, cols], flat[j + k, cols]], -1)


def _json_default(v):
    if isinstance(v, (np.generic, np.ndarray)):
        return v.tolist()
    return str(v)


def load_posterior(path) -> Posterior:
    """Read a posterior written by :meth:`Posterior.to_netcdf`.

    Parameters
    ----------
    path : str or PathLike
        A NetCDF file written by :meth:`Posterior.to_netcdf`.

    Returns
    -------
    Posterior
        Equal to the one written: draws, meta, sample_stats, prior draws and parameters,
        method, exact moments, extra, attrs and grid. Files written before the attrs and the
        grid were stored give ``attrs`` from the string attributes and ``grid=None``.
    """
    import arviz as az

    idata = az.from_netcdf(str(path))
    draws = idata.posterior["alpha"].values
    cd = idata.constant_data
    stored = json.loads(idata.posterior.attrs.get(_STORE_ATTR, "null")) or {}
    meta_cols = stored.get("meta_columns") or [c for c in _META_COLUMNS if c in cd]
    meta = pd.DataFrame({c: cd[c].values for c in meta_cols})
    stats = {}
    if "sample_stats" in idata.groups():
        stats = {k: idata.sample_stats[k].values for k in idata.sample_stats.data_vars}
    prior_draws = idata.prior["alpha"].values if "prior" in idata.groups() else None
    prior_params = {k[6:]: cd[k].values for k in cd.data_vars if k.startswith("prior_")}
    extra = {k[5:]: cd[k].values for k in cd.data_vars if k.startswith("diag_")}
    em = None
    if "exact_mean" in cd:
        em = (cd["exact_mean"].values, cd["exact_sd"].values)
    method = idata.posterior.attrs.get("method", "hmc")
    if "attrs" in stored:
        attrs = stored["attrs"]
    else:  # an older file: the string attributes other than ArviZ's own
        skip = {
            "method",
            "created_at",
            "arviz_version",
            "inference_library",
            "inference_library_version",
            _STORE_ATTR,
        }
        attrs = {k: v for k, v in idata.posterior.attrs.items() if k not in skip}
    grid = None
    if "grid_alpha" in cd:
        grid = (cd["grid_alpha"].values, cd["grid_density"].values)
    variables = {k: idata.posterior[k].values for k in idata.posterior.data_vars if k != "alpha"}
    return Posterior(draws, meta, stats, prior_draws, prior_params, method, em, extra, attrs, grid, variables)
