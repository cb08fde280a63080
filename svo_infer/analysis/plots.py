"""Figures for SVO estimates: traces with credible bands, speed profiles, road snapshots,
the paper's merge case-study figure, and an ArviZ trace plot.

Every function returns a :class:`matplotlib.figure.Figure`, accepts an existing ``ax``
where that makes sense, and saves a PNG at 150 dpi when ``path`` is given. Figures are
built with :class:`matplotlib.figure.Figure` directly (rendered by Agg), never through
``pyplot``: nothing changes the user's backend, no global figure list grows, and the
functions work headless. In a notebook, display a returned figure with
``IPython.display.display(fig)`` or just leave it as the cell's last value.

Units: angles in radians (with a degrees axis on the right), time in seconds, positions
in metres, speeds in m/s.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

__all__ = [
    "plot_svo_trace",
    "plot_speed_profiles",
    "plot_road_snapshot",
    "plot_case_study",
    "plot_posterior",
    "plot_svo_heatmap",
    "SVO_REFERENCES",
    "DPI",
]

DPI = 150

#: Reference orientations drawn on SVO traces: (angle [rad], label).
SVO_REFERENCES = (
    (0.0, "individualistic (0)"),
    (math.pi / 4, "prosocial (π/4)"),
    (math.pi / 2, "altruistic (π/2)"),
)


# ---------------------------------------------------------------------- helpers
def _require(df, columns: Iterable[str], what: str) -> None:
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"{what} must be a pandas DataFrame, got {type(df).__name__}")
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(
            f"{what} is missing column(s) {', '.join(repr(c) for c in missing)}; "
            f"it has {list(df.columns)}"
        )


def _new_axes(ax: Axes | None, figsize=(8, 4)) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot()


def _save(fig: Figure, path) -> Figure:
    if path is not None:
        path = os.fspath(path)
        d = os.path.dirname(path)
        if d:
            os.makedirs(d, exist_ok=True)
        fig.savefig(path, dpi=DPI)
    return fig


def _vehicle_list(df: pd.DataFrame, vehicles, what: str) -> list:
    present = list(pd.unique(df["vehicle_id"]))
    if vehicles is None:
        return present
    if np.isscalar(vehicles):
        vehicles = [vehicles]
    vehicles = list(vehicles)
    unknown = [v for v in vehicles if v not in set(present)]
    if unknown:
        raise ValueError(f"{what} has no rows for vehicle id(s) {unknown}; it has {present[:20]}")
    return vehicles


def _colours(vehicles: Sequence) -> dict:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return {v: cmap(i % 10) for i, v in enumerate(vehicles)}


def _degree_axis(ax: Axes):
    sec = ax.secondary_yaxis("right", functions=(np.degrees, np.radians))
    sec.set_ylabel("SVO α [deg]")
    return sec


# ---------------------------------------------------------------------- SVO trace
def _time_col(table: pd.DataFrame) -> str:
    """The time an SVO row belongs to: the scored action's time (``t_action``, first-action
    scoring: the HMM's α_t) when the table has it, else the window's end (``t_end``)."""
    return "t_action" if "t_action" in table.columns else "t_end"


def plot_svo_trace(
    table: pd.DataFrame,
    vehicles=None,
    truth: pd.DataFrame | None = None,
    ax: Axes | None = None,
    path=None,
    hdi_cols: tuple[str, str] = ("hdi_low", "hdi_high"),
    colours: dict | None = None,
) -> Figure:
    """Posterior SVO per vehicle along time, with its credible band.

    :param table: tidy DataFrame, one row per vehicle per window: ``vehicle_id``,
        ``t_end`` [s], ``mean`` [rad] and the two ``hdi_cols`` [rad] (``sd`` is not used); drawn
        at ``t_action`` [s] (the scored action's time) when the table has that column; with an
        ``hdi_set`` column (``update="hmm"``) the band is that set of intervals, broken where
        the posterior is multimodal.
    :param vehicles: ids to draw (default: all, in order of appearance).
    :param truth: optional DataFrame ``vehicle_id, t, alpha`` [s, rad], drawn dashed in
        the vehicle's colour.
    :param hdi_cols: the band's lower and upper columns.
    :param colours: optional ``{vehicle_id: colour}``.
    """
    lo_col, hi_col = hdi_cols
    _require(table, ["vehicle_id", "t_end", "mean", lo_col, hi_col], "SVO table")
    tcol = _time_col(table)
    if truth is not None:
        _require(truth, ["vehicle_id", "t", "alpha"], "truth")
    vehicles = _vehicle_list(table, vehicles, "SVO table")
    colours = colours or _colours(vehicles)
    fig, ax = _new_axes(ax)
    notes = []
    for v in vehicles:
        rows = table[table["vehicle_id"] == v].sort_values(tcol)
        t = rows[tcol].to_numpy(float)
        c = colours[v]
        if "hdi_set" in rows.columns and (lo_col, hi_col) == ("hdi_low", "hdi_high"):
            # a set of intervals per step (update="hmm"): a multimodal band is drawn broken
            from svo_infer.temporal.hmm import parse_hdi_set

            dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.2
            ivs = [(tk, a, b) for tk, hs in zip(t, rows["hdi_set"], strict=True) for a, b in parse_hdi_set(hs)]
            tk, a, b = (np.array(x, float) for x in zip(*ivs, strict=True))
            ax.bar(tk, b - a, bottom=a, width=dt, color=c, alpha=0.25, linewidth=0, label=f"vehicle {v} band")
        else:
            ax.fill_between(
                t, rows[lo_col].to_numpy(float), rows[hi_col].to_numpy(float),
                color=c, alpha=0.25, linewidth=0, label=f"vehicle {v} band",
            )
        ax.plot(t, rows["mean"].to_numpy(float), color=c, lw=1.8, label=f"vehicle {v}")
        note = _serial_note(rows)
        if note:
            notes.append(f"vehicle {v}: {note}")
        _sign_band(ax, rows, t, c)
        if truth is not None:
            tr = truth[truth["vehicle_id"] == v].sort_values("t")
            if len(tr):
                ax.plot(tr["t"].to_numpy(float), tr["alpha"].to_numpy(float), color=c,
                        ls="--", lw=1.3, label=f"vehicle {v} truth")
    # reference orientations, labelled inside the axes at the left edge
    for angle, label in SVO_REFERENCES:
        ax.axhline(angle, color="0.45", lw=0.8, ls=":", zorder=0)
        ax.annotate(label, xy=(0.005, angle), xycoords=("axes fraction", "data"),
                    xytext=(2, 2), textcoords="offset points", fontsize=7, color="0.35",
                    va="bottom", ha="left")
    lo_data = np.nanmin(table[lo_col].to_numpy(float)) if len(table) else 0.0
    hi_data = np.nanmax(table[hi_col].to_numpy(float)) if len(table) else math.pi / 2
    if {"sign_unidentified", "abs_hdi_high"} <= set(table.columns) and table["sign_unidentified"].any():
        lo_data = min(lo_data, -np.nanmax(table.loc[table["sign_unidentified"].astype(bool), "abs_hdi_high"]))
    if truth is not None and len(truth):
        lo_data = min(lo_data, np.nanmin(truth["alpha"].to_numpy(float)))
        hi_data = max(hi_data, np.nanmax(truth["alpha"].to_numpy(float)))
    lo_lim, hi_lim = min(lo_data, -0.1), max(hi_data, math.pi / 2 + 0.1)
    pad = 0.05 * (hi_lim - lo_lim)
    ax.set_ylim(lo_lim - pad, hi_lim + pad)
    ax.set_ylabel("SVO α [rad]")
    ax.set_xlabel("time of the scored action [s]" if tcol == "t_action" else "window end [s]")
    _degree_axis(ax)
    handles, labels = ax.get_legend_handles_labels()
    keep = [i for i, lab in enumerate(labels) if not lab.endswith(" band")]
    keep = [i for j, i in enumerate(keep) if labels[i] not in [labels[k] for k in keep[:j]]]  # one "sign" entry
    # legend above the axes (right), so it never hides a band or a reference label
    ax.legend([handles[i] for i in keep], [labels[i] for i in keep], fontsize=7,
              loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=min(len(keep), 4),
              frameon=False, borderaxespad=0.2)
    ax.grid(alpha=0.2)
    if notes:  # the serial check of each flagged or tempered track, inside the axes (bottom right)
        ax.text(0.995, 0.01, "\n".join(notes), transform=ax.transAxes, ha="right", va="bottom", fontsize=6.5,
                color="0.2", bbox=dict(boxstyle="round,pad=0.25", fc="white", ec="0.7", alpha=0.85))
    return _save(fig, path)


def _serial_note(rows: pd.DataFrame) -> str:
    """A track's serial check (``track(serial=...)``) for the figure: flagged and not tempered —
    its bands are too narrow; tempered — by which power; else empty."""
    if "serial_temper" in rows and len(rows):
        return f"likelihood tempered for serial dependence (λ = {float(rows['serial_temper'].iloc[0]):.2f})"
    if "misfit_serial" in rows and len(rows) and bool(rows["misfit_serial"].iloc[0]):
        return (f"residuals serially dependent (r = {float(rows['serial_r1'].iloc[0]):.2f}): band too narrow, "
                f"see --serial adjust")
    return ""


def _sign_band(ax: Axes, rows: pd.DataFrame, t: np.ndarray, colour) -> None:
    """Where the data do not identify the sign of α (column ``sign_unidentified``): the folded
    band ``abs_hdi_low … abs_hdi_high`` of |α| and its mirror, hatched in the vehicle's colour."""
    if "sign_unidentified" not in rows.columns or not {"abs_hdi_low", "abs_hdi_high"} <= set(rows.columns):
        return
    flag = rows["sign_unidentified"].to_numpy(bool)
    if not flag.any():
        return
    lo, hi = rows["abs_hdi_low"].to_numpy(float), rows["abs_hdi_high"].to_numpy(float)
    for a, b, label in ((lo, hi, "sign not identified"), (-hi, -lo, None)):
        ax.fill_between(t, a, b, where=flag, interpolate=False, step=None, facecolor="none",
                        edgecolor=colour, hatch="///", linewidth=0.0, alpha=0.8, label=label)


# ---------------------------------------------------------------------- speed
def plot_speed_profiles(
    tracks: pd.DataFrame,
    vehicles,
    ax: Axes | None = None,
    path=None,
    t_range: tuple[float, float] | None = None,
    colours: dict | None = None,
) -> Figure:
    """Speed [m/s] against time [s] for the given vehicles of a canonical track table
    (columns ``vehicle_id, t, speed``); ``t_range=(t0, t1)`` limits the time shown."""
    _require(tracks, ["vehicle_id", "t", "speed"], "tracks")
    vehicles = _vehicle_list(tracks, vehicles, "tracks")
    colours = colours or _colours(vehicles)
    fig, ax = _new_axes(ax, figsize=(8, 3))
    for v in vehicles:
        rows = tracks[tracks["vehicle_id"] == v].sort_values("t")
        if t_range is not None:
            rows = rows[(rows["t"] >= t_range[0]) & (rows["t"] <= t_range[1])]
        ax.plot(rows["t"].to_numpy(float), rows["speed"].to_numpy(float), color=colours[v],
                lw=1.6, label=f"vehicle {v}")
    if t_range is not None:
        ax.set_xlim(*t_range)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [m/s]")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.2)
    return _save(fig, path)


# ---------------------------------------------------------------------- road
def _lane_boundaries(tracks: pd.DataFrame) -> list[float] | None:
    if "lane_id" not in tracks.columns:
        return None
    centres = tracks.groupby("lane_id")["y"].median().sort_values().to_numpy(float)
    if len(centres) < 2:
        return None
    mids = list((centres[1:] + centres[:-1]) / 2)
    w0 = centres[1] - centres[0]
    w1 = centres[-1] - centres[-2]
    return [centres[0] - w0 / 2, *mids, centres[-1] + w1 / 2]


def plot_road_snapshot(
    tracks: pd.DataFrame,
    vehicles,
    ax: Axes | None = None,
    path=None,
    colours: dict | None = None,
) -> Figure:
    """x–y trajectories [m] of ``vehicles`` (bold, start ○ and end ▶ markers) over the
    lanes, with the other vehicles present in the same x range and time span drawn faint.
    Lane lines come from ``lane_id`` (boundaries halfway between lane-centre medians) when
    the table has it. The axes are not equal-aspect (x spans ~100 m, y ~15 m)."""
    _require(tracks, ["vehicle_id", "t", "x", "y"], "tracks")
    vehicles = _vehicle_list(tracks, vehicles, "tracks")
    colours = colours or _colours(vehicles)
    fig, ax = _new_axes(ax, figsize=(8, 2.6))
    sel = tracks[tracks["vehicle_id"].isin(vehicles)]
    x0, x1 = float(sel["x"].min()), float(sel["x"].max())
    t0, t1 = float(sel["t"].min()), float(sel["t"].max())
    near = tracks[
        ~tracks["vehicle_id"].isin(vehicles)
        & tracks["x"].between(x0, x1)
        & tracks["t"].between(t0, t1)
    ]
    ys = pd.concat([sel["y"], near["y"]]).to_numpy(float)
    bounds = _lane_boundaries(pd.concat([sel, near]) if "lane_id" in tracks.columns else sel)
    if bounds is not None:
        y_lo, y_hi = bounds[0], bounds[-1]
    else:
        y_lo, y_hi = float(np.nanmin(ys)) - 1.0, float(np.nanmax(ys)) + 1.0
    ax.axhspan(y_lo, y_hi, color="0.93", zorder=0)
    if bounds is not None:
        for i, b in enumerate(bounds):
            edge = i in (0, len(bounds) - 1)
            ax.axhline(b, color="0.5", lw=1.2 if edge else 0.8, ls="-" if edge else (0, (6, 6)),
                       zorder=0.5)
    for _v, rows in near.groupby("vehicle_id"):
        rows = rows.sort_values("t")
        ax.plot(rows["x"], rows["y"], color="0.6", lw=0.8, alpha=0.6, zorder=1)
    for v in vehicles:
        rows = sel[sel["vehicle_id"] == v].sort_values("t")
        x, y = rows["x"].to_numpy(float), rows["y"].to_numpy(float)
        c = colours[v]
        ax.plot(x, y, color=c, lw=2.0, label=f"vehicle {v}", zorder=3)
        ax.plot(x[:1], y[:1], "o", color=c, ms=6, mfc="white", zorder=4)
        ax.plot(x[-1:], y[-1:], ">", color=c, ms=7, zorder=4)
    pad_x = 0.02 * max(x1 - x0, 1.0)
    ax.set_xlim(x0 - pad_x, x1 + pad_x)
    pad_y = 0.08 * max(y_hi - y_lo, 1.0)
    ax.set_ylim(y_lo - pad_y, y_hi + pad_y)
    ax.annotate("", xy=(0.16, 0.9), xytext=(0.02, 0.9), xycoords="axes fraction",
                arrowprops=dict(arrowstyle="->", color="0.25", lw=1.2))
    ax.text(0.17, 0.9, "direction of travel", transform=ax.transAxes, fontsize=7,
            va="center", color="0.25")
    ax.set_xlabel("x (longitudinal) [m]")
    ax.set_ylabel("y (lateral) [m]")
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    handles += [Line2D([], [], ls="", marker="o", mfc="white", color="0.3"),
                Line2D([], [], ls="", marker=">", color="0.3")]
    labels += ["start", "end"]
    ax.legend(handles, labels, fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.0),
              ncol=len(labels), frameon=False, borderaxespad=0.2)
    return _save(fig, path)


# ---------------------------------------------------------------------- case study
def plot_case_study(
    table: pd.DataFrame,
    tracks: pd.DataFrame,
    vehicles,
    truth: pd.DataFrame | None = None,
    path=None,
    title: str | None = None,
) -> Figure:
    """The paper's case-study figure: road snapshot (top), SVO traces with credible bands
    (middle), speed profiles (bottom); middle and bottom share the time axis, and each
    vehicle has the same colour in all three panels."""
    _require(table, ["vehicle_id", "t_end", "mean", "hdi_low", "hdi_high"], "SVO table")
    _require(tracks, ["vehicle_id", "t", "x", "y", "speed"], "tracks")
    vehicles = _vehicle_list(table, vehicles, "SVO table")
    _vehicle_list(tracks, vehicles, "tracks")
    colours = _colours(vehicles)
    fig = Figure(figsize=(8.5, 9.5), layout="constrained")
    gs = fig.add_gridspec(3, 1, height_ratios=[1.0, 1.5, 1.0])
    ax_road = fig.add_subplot(gs[0])
    ax_svo = fig.add_subplot(gs[1])
    ax_speed = fig.add_subplot(gs[2], sharex=ax_svo)
    plot_road_snapshot(tracks, vehicles, ax=ax_road, colours=colours)
    plot_svo_trace(table, vehicles, truth=truth, ax=ax_svo, colours=colours)
    tcol = _time_col(table)
    t_lo = float(table[tcol].min())
    t_hi = float(table[tcol].max())
    sub = tracks[tracks["vehicle_id"].isin(vehicles)]
    t_lo = min(t_lo, float(sub["t"].min()))
    t_hi = max(t_hi, float(sub["t"].max()))
    plot_speed_profiles(tracks, vehicles, ax=ax_speed, t_range=(t_lo, t_hi), colours=colours)
    ax_svo.tick_params(labelbottom=False)
    ax_svo.set_xlabel("")
    ax_road.set_title("road snapshot", fontsize=9, loc="left")
    # short: the legend sits above the axes on the right (an HDI set is drawn broken where multimodal)
    ax_svo.set_title("SVO posterior (mean, 90 % HDI set)" if "hdi_set" in table.columns
                     else "SVO posterior (mean and credible band)", fontsize=9, loc="left")
    ax_speed.set_title("speed", fontsize=9, loc="left")
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


# ---------------------------------------------------------------------- ArviZ
def plot_posterior(idata_or_draws, path=None, var_name: str = "alpha", max_windows: int = 4):
    """ArviZ trace plot (density and trace per window) of the first ``max_windows``
    windows of ``var_name``.

    :param idata_or_draws: an :class:`arviz.InferenceData` whose posterior has
        ``var_name`` with dims ``(chain, draw, window)``, or an array of draws of shape
        ``(chains, draws, windows)`` (converted with ``az.from_dict``).
    """
    import arviz as az

    if isinstance(idata_or_draws, az.InferenceData):
        idata = idata_or_draws
        if "posterior" not in idata.groups():
            raise ValueError("InferenceData has no 'posterior' group")
    else:
        draws = np.asarray(idata_or_draws, dtype=float)
        if draws.ndim != 3:
            raise ValueError(
                f"draws must have shape (chains, draws, windows), got {draws.shape}"
            )
        idata = az.from_dict(posterior={var_name: draws}, dims={var_name: ["window"]})
    post = idata.posterior
    if var_name not in post.data_vars:
        raise ValueError(
            f"posterior is missing variable {var_name!r}; it has {list(post.data_vars)}"
        )
    var = post[var_name]
    coords = None
    n_rows = 1
    if "window" in var.dims:
        windows = var["window"].values[:max_windows]
        coords = {"window": list(windows)}
        n_rows = len(windows)
    fig = Figure(figsize=(9, 1.9 * n_rows + 0.6), layout="constrained")
    axes = np.atleast_2d(fig.subplots(n_rows, 2, squeeze=False))
    az.plot_trace(idata, var_names=[var_name], coords=coords, compact=False, axes=axes)
    for row in axes:
        row[0].set_xlabel(f"{var_name} [rad]", fontsize=8)
        row[1].set_xlabel("draw", fontsize=8)
    return _save(fig, path)


# ---------------------------------------------------------------------- HMM heat map
def plot_svo_heatmap(result, path=None, vehicles=None, which: Sequence[str] = ("smoothed", "filtered"),
                     truth: pd.DataFrame | None = None, time_col: str = "t_action") -> Figure:
    """Density heat map over (time, α) of the ``update="hmm"`` grid marginals, one row of
    panels per vehicle and one column per marginal in ``which``, with the modes drawn on it.

    :param result: :class:`~svo_infer.temporal.sequential.TrackResult` of ``track(..., update="hmm")``
        (needs ``result.marginals``).
    :param path: where to save the PNG (optional).
    :param vehicles: ids to draw (default: all, in the table's order).
    :param which: ``"smoothed"`` (α_t given the whole track) and/or ``"filtered"`` (given the
        actions up to t).
    :param truth: optional DataFrame ``vehicle_id, t, alpha`` [s, rad], drawn as a white line.
    :param time_col: the table's time column [s] (default the time of the scored action).
    Colour: density [1/rad] on a square-root scale; dots: modes, sized by their mass.
    """
    from matplotlib.colors import PowerNorm

    marg = getattr(result, "marginals", None)
    if not marg:
        raise ValueError("plot_svo_heatmap needs a TrackResult of track(..., update='hmm')")
    table = result.table
    tcol = time_col if time_col in table.columns else "t_end"
    vehicles = _vehicle_list(table, vehicles, "SVO table")
    which = [which] if isinstance(which, str) else list(which)
    for w in which:
        if w not in ("smoothed", "filtered"):
            raise ValueError(f"plot_svo_heatmap: which must name 'smoothed' or 'filtered', found {w!r}")
    grid = np.asarray(marg["grid"])
    fig = Figure(figsize=(5.2 * len(which), 2.6 * len(vehicles) + 0.4), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(vehicles), len(which), squeeze=False))
    vmax = max(float(np.nanmax(marg[w])) for w in which)
    norm = PowerNorm(0.5, vmin=0.0, vmax=vmax)
    mesh = None
    for i, v in enumerate(vehicles):
        rows = np.flatnonzero(table["vehicle_id"].to_numpy() == v)
        rows = rows[np.argsort(table[tcol].to_numpy()[rows], kind="stable")]
        t = table[tcol].to_numpy(float)[rows]
        for j, w in enumerate(which):
            ax = axes[i, j]
            dt = np.median(np.diff(t)) if len(t) > 1 else 0.2
            mesh = ax.pcolormesh(np.r_[t - dt / 2, t[-1] + dt / 2], _edges(grid), marg[w][rows].T,
                                 norm=norm, cmap="magma", shading="flat", rasterized=True)
            pts = marg[f"{w}_modes"]
            mass = marg[f"{w}_mode_masses"]
            for k, r in enumerate(rows):
                ax.scatter(np.full(len(pts[r]), t[k]), pts[r], s=4 + 16 * np.asarray(mass[r]),
                           color="cyan", linewidths=0, zorder=3)
            if truth is not None:
                tr = truth[truth["vehicle_id"] == v].sort_values("t")
                ax.plot(tr["t"], tr["alpha"], color="white", ls="--", lw=1.2, label="truth")
            for angle, _ in SVO_REFERENCES:
                ax.axhline(angle, color="0.7", lw=0.5, ls=":")
            ax.set_ylim(grid[0], grid[-1])
            ax.set_xlim(t[0] - dt / 2, t[-1] + dt / 2)
            ax.set_title(f"vehicle {v}: {w}", fontsize=9)
            ax.set_xlabel("time of the scored action [s]" if tcol == "t_action" else "window end [s]")
            ax.set_ylabel("SVO α [rad]")
    attrs = table.attrs
    if "rho" in attrs:
        fig.suptitle(f"α(t) hidden Markov chain: ρ = {attrs['rho']:.3g}/step, τ = {attrs.get('tau', 0):.3g} "
                     f"rad/step; dots = modes ≥ {attrs.get('mode_share', 0.1):.0%}", fontsize=9)
    fig.colorbar(mesh, ax=axes, label="density [1/rad]", shrink=0.8)
    return _save(fig, path)


def _edges(x: np.ndarray) -> np.ndarray:
    mid = 0.5 * (x[1:] + x[:-1])
    return np.r_[x[0] - (mid[0] - x[0]), mid, x[-1] + (x[-1] - mid[-1])]
