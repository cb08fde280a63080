"""Metrics, baselines, the paper's ablations, and the tables and figure (paper Sec. IV).

Metrics (positions in metres, over K samples per clip, averaged over clips):

* ``minADE_K`` = mean_i min_k 1/Tf Σ_t ‖ŷ_ikt − y_it‖ and ``minFDE_K`` = mean_i min_k ‖ŷ_ikT − y_iT‖
  (the minimum for FDE is taken separately, as is usual).
* ``RMSE@h s`` = sqrt(mean_i ‖ŷ_i(h) − y_i(h)‖²) at the frame h / dt after the prediction
  origin, for h = 1…5 s, as in the NGSIM/HighD literature (CS-LSTM, PiP). **Which ŷ**: by
  default the best-of-K trajectory by ADE (``rmse_on="best"``), the same selection the paper's
  min-metrics use; ``rmse_on="mean"`` uses the mean of the K samples instead. The tables say
  which one they hold.

Baselines: constant velocity and constant acceleration from the target's last history
state (deterministic: their minADE is their ADE).

Ablations (paper Table VI): vanilla DDPM (no SVO, no plan; a separately trained model), fixed
α ∈ {0°, 45°, 90°} (the full model with α fixed), without the EV plan (a separately trained
model), and the full model with fewer steps (120 of 200: ``round(0.6 S)`` of the S steps
used) — all with the same reverse-diffusion solver.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from ._deprecated import renamed_keyword
from .features import cv_extrapolation
from .predict import Prediction, Predictor, predict

__all__ = [
    "min_ade",
    "min_fde",
    "best_of_k",
    "rmse_at",
    "trajectory_metrics",
    "constant_velocity",
    "constant_acceleration",
    "Evaluation",
    "evaluate",
    "write_report",
    "plot_predictions",
    "HORIZONS",
    "energy_score",
    "kde_scores",
    "full_metrics",
]

HORIZONS = (1, 2, 3, 4, 5)  # [s]


def _as_k(pred):
    pred = torch.as_tensor(pred, dtype=torch.float64)
    return pred[:, None] if pred.dim() == 3 else pred


def min_ade(pred, gt) -> float:
    """minADE_K [m]: pred (N, K, Tf, 2) or (N, Tf, 2), gt (N, Tf, 2)."""
    pred = _as_k(pred)
    return float((pred - gt[:, None]).norm(dim=-1).mean(-1).min(1).values.mean())


def min_fde(pred, gt) -> float:
    """minFDE_K [m]."""
    pred = _as_k(pred)
    return float((pred[:, :, -1] - gt[:, None, -1]).norm(dim=-1).min(1).values.mean())


def best_of_k(pred, gt) -> torch.Tensor:
    """The sample with the smallest ADE per clip, (N, Tf, 2)."""
    pred = _as_k(pred)
    i = (pred - gt[:, None]).norm(dim=-1).mean(-1).argmin(1)
    return pred[torch.arange(pred.shape[0]), i]


def rmse_at(pred, gt, dt: float = 0.2, horizons=HORIZONS) -> dict:
    """RMSE [m] at each horizon [s] of one prediction per clip, pred (N, Tf, 2)."""
    out = {}
    for h in horizons:
        j = int(round(h / dt)) - 1
        if j >= gt.shape[1]:
            continue
        out[h] = float(((pred[:, j] - gt[:, j]) ** 2).sum(-1).mean().sqrt())
    return out


def trajectory_metrics(pred, gt, dt: float = 0.2, rmse_on: str = "best") -> dict:
    """minADE, minFDE and RMSE@1–5 s of pred (N, K, Tf, 2) against gt (N, Tf, 2)."""
    pred = _as_k(pred)
    if rmse_on == "best":
        single = best_of_k(pred, gt)
    elif rmse_on == "mean":
        single = pred.mean(1)
    else:
        raise ValueError(f"rmse_on must be 'best' or 'mean', found {rmse_on!r}")
    out = {"minADE": min_ade(pred, gt), "minFDE": min_fde(pred, gt)}
    for h, v in rmse_at(single, gt, dt).items():
        out[f"RMSE@{h}s"] = v
    return out


def constant_velocity(clips) -> torch.Tensor:
    """Constant-velocity prediction (N, Tf, 2) [m] from the last history state."""
    return clips.target_history[:, -1, None, :2] + cv_extrapolation(clips)


def constant_acceleration(clips) -> torch.Tensor:
    """Constant-acceleration prediction (N, Tf, 2) [m] from the last history state."""
    a = clips.target_history[:, -1, 4:6]
    t = torch.arange(1, clips.future_len + 1, dtype=a.dtype) * clips.dt
    return constant_velocity(clips) + 0.5 * a[:, None, :] * (t**2)[None, :, None]


@dataclass
class Evaluation:
    """Results of :func:`evaluate`.

    Attributes
    ----------
    main : DataFrame
        One row per model (baselines, ours): minADE, minFDE, RMSE@1s…5s [m].
    ablation : DataFrame
        One row per variant: Variant, ADE, FDE (minADE_K / minFDE_K) [m], Steps.
    prediction : Prediction
        The full model's prediction (for the figure).
    settings : dict
        K, sampler (the solver's name), steps, rmse_on, dataset.
    """

    main: pd.DataFrame
    ablation: pd.DataFrame
    prediction: Prediction
    settings: dict


def evaluate(
    model: Predictor,
    clips,
    alpha,
    *,
    vanilla: Predictor | None = None,
    no_plan: Predictor | None = None,
    k: int = 20,
    solver: str | None = None,
    steps: int | None = None,
    fixed_alpha_deg=(0, 45, 90),
    rmse_on: str = "best",
    seed: int = 0,
    dataset: str = "toy",
    progress: bool = False,
    variance: str = "beta",
    eta: float = 0.0,
    spacing: str = "time",
    sampler: str | None = None,
) -> Evaluation:
    """Evaluate the full model, the baselines and the ablations on a held-out split.

    Parameters
    ----------
    model : Predictor
        The full model (SVO + plan + history).
    clips : Clips
        Held-out clips.
    alpha : α draws per clip (see :func:`diffusion.predict.predict`).
    vanilla, no_plan : Predictor, optional
        Separately trained ablation models (``use_svo=False, use_plan=False`` and
        ``use_plan=False``); their rows are left out when not given.
    k : int, default 20
        Samples per clip (one per α draw).
    solver, steps : the solver for every variant (default DDPM with the model's T steps).
    variance, eta, spacing : the solver's options (:func:`diffusion.predict.predict`).
    fixed_alpha_deg : tuple of float
        Fixed-SVO ablations [deg].
    rmse_on : {"best", "mean"}
    sampler : str, optional
        Deprecated name of ``solver``.
    """
    solver = renamed_keyword("evaluate", "sampler", "solver", sampler, solver, "ddpm")
    gt = clips.target_future
    S = steps or (model.config.steps if solver == "ddpm" else min(50, model.config.steps))
    reduced = max(1, int(round(0.6 * S)))
    kw = dict(
        k=k,
        solver=solver,
        seed=seed,
        progress=progress,
        variance=variance,
        eta=eta,
        spacing=spacing,
    )
    rows, abl = [], []

    def add_main(name, pred):
        rows.append({"Model": name, **trajectory_metrics(pred, gt, clips.dt, rmse_on)})

    def add_abl(name, pred, n_steps):
        abl.append(
            {"Variant": name, "ADE": min_ade(pred, gt), "FDE": min_fde(pred, gt), "Steps": n_steps}
        )

    add_main("Constant velocity", constant_velocity(clips))
    add_main("Constant acceleration", constant_acceleration(clips))
    if vanilla is not None:
        pv = predict(vanilla, clips, None, steps=S, **kw).trajectories
        add_main("Vanilla DDPM", pv)
        add_abl("DDPM (no social/plan)", pv, S)
    main_pred = predict(model, clips, alpha, steps=S, **kw)
    for deg in fixed_alpha_deg:
        p = predict(model, clips, math.radians(deg), steps=S, **kw).trajectories
        add_abl(f"Fixed alpha={deg:g} deg", p, S)
    if no_plan is not None:
        p = predict(no_plan, clips, alpha, steps=S, **kw).trajectories
        add_abl("Without EV future plan", p, S)
    p_red = predict(model, clips, alpha, steps=reduced, **kw).trajectories
    add_abl("SocialTraj (ours)", p_red, reduced)
    add_abl("SocialTraj (ours)", main_pred.trajectories, S)
    add_main("SocialTraj (ours)", main_pred.trajectories)
    settings = {
        "K": k,
        "sampler": solver,
        "steps": S,
        "rmse_on": rmse_on,
        "dataset": dataset,
        "clips": len(clips),
    }
    return Evaluation(pd.DataFrame(rows), pd.DataFrame(abl), main_pred, settings)


# ---------------------------------------------------------------------- tables and figure
def _markdown(df: pd.DataFrame, floatfmt="{:.2f}") -> str:
    cols = list(df.columns)
    fmt = lambda v: floatfmt.format(v) if isinstance(v, (float, np.floating)) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join([" --- "] * len(cols)) + "|"]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join(fmt(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def _write(df: pd.DataFrame, out_dir: str, stem: str, title: str, note: str) -> list:
    md = os.path.join(out_dir, stem + ".md")
    csv_path = os.path.join(out_dir, stem + ".csv")
    with open(md, "w") as f:
        f.write(f"### {title}\n\n{_markdown(df)}\n\n{note}\n")
    df.to_csv(csv_path, index=False, quoting=csv.QUOTE_MINIMAL)
    return [md, csv_path]


def write_report(
    ev: Evaluation, out_dir, clips=None, figure_clips=3, figure_kw: dict | None = None
) -> list:
    """Write the main, RMSE and ablation tables (markdown + CSV) and, when ``clips`` is
    given, ``predictions.png``, into ``out_dir``; returns the paths written. ``figure_clips``
    is a count (the first clips) or a list of clip indices; ``figure_kw`` goes to
    :func:`plot_predictions` (e.g. ``lane_width``, ``alpha_range``).

    Layouts follow the paper: the main table (Table IV) has one row per model with minADE /
    minFDE; the RMSE table (Table V) has one row per prediction duration and one column per
    model; the ablation table (Table VI) has Variant, ADE, FDE, Steps.
    """
    os.makedirs(out_dir, exist_ok=True)
    s = ev.settings
    note = (
        f"{s['dataset']}: {s['clips']} held-out clips, K = {s['K']} samples per clip, "
        f"{s['sampler'].upper()} sampler with {s['steps']} steps; metres. RMSE uses the "
        f"{'best-of-K (by ADE)' if s['rmse_on'] == 'best' else 'mean of the K'} prediction."
    )
    ds = s["dataset"]
    main = ev.main[["Model", "minADE", "minFDE"]].rename(
        columns={"minADE": f"{ds} minADE", "minFDE": f"{ds} minFDE"}
    )
    paths = _write(main, out_dir, "main_table", "Comparison with each model", note)
    rcols = [c for c in ev.main.columns if c.startswith("RMSE@")]
    rmse = ev.main.set_index("Model")[rcols].T
    rmse.index = [c.split("@")[1] for c in rcols]
    rmse = rmse.reset_index().rename(columns={"index": "Prediction duration"})
    paths += _write(rmse, out_dir, "rmse_table", f"RMSE of each model on {ds}", note)
    abl = ev.ablation.rename(columns={"ADE": f"{ds} ADE", "FDE": f"{ds} FDE"})
    paths += _write(abl, out_dir, "ablation_table", "Ablation studies for core components", note)
    if clips is not None:
        fk = dict(figure_kw or {})
        if isinstance(figure_clips, (int, np.integer)):
            fk.setdefault("n", int(figure_clips))
        else:
            fk.setdefault("indices", list(figure_clips))
        paths.append(
            plot_predictions(clips, ev.prediction, os.path.join(out_dir, "predictions.png"), **fk)
        )
    return paths


def plot_predictions(
    clips,
    prediction: Prediction,
    path,
    indices=None,
    n: int = 3,
    *,
    lane_width: float | None = None,
    alpha_range=(0.0, math.pi / 2),
    alpha_true=None,
    title: str | None = None,
):
    """Predicted trajectories over the road, as in the paper's qualitative figure.

    One row per clip. Left: the road (x relative to the target's position at the prediction
    origin): lane lines, every vehicle's observed history (solid), the ego's plan (red), the
    target's predicted samples (dotted, a dot per future step, coloured by α over
    ``alpha_range`` [rad], with a colour bar) drawn over its ground truth (green). Right: the
    longitudinal deviation from constant velocity, x − x_CV [m], against time [s] for the same
    samples and the ground truth — where yielding (an SVO effect of a few metres over ~100 m
    of road) is visible. Returns ``path``.

    Lane lines: ``lane_width=None`` draws the toy road (3.5 m lanes centred on y = 0, ±3.5);
    otherwise lane boundaries at ``y = −k · lane_width`` (the simulator's and the datasets'
    convention, lane 1 leftmost with its left edge at y = 0) over the panel's range. The
    y-range is fitted to the vehicles shown. ``alpha_true`` (N,) [rad] adds the true α to
    each panel's title.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if indices is None:
        indices = list(range(min(n, len(clips))))
    fig, axes = plt.subplots(
        len(indices),
        2,
        figsize=(13, 2.8 * len(indices)),
        squeeze=False,
        gridspec_kw={"width_ratios": [2.3, 1]},
    )
    cv_all = constant_velocity(clips)
    tt = torch.arange(1, clips.future_len + 1, dtype=torch.float64) * clips.dt
    cmap = plt.get_cmap("viridis")
    a_lo, a_hi = float(alpha_range[0]), float(alpha_range[1])
    norm = matplotlib.colors.Normalize(a_lo, a_hi)
    for row, i in enumerate(indices):
        ax, ax2 = axes[row, 0], axes[row, 1]
        x0 = float(clips.target_history[i, -1, 0])
        shift = torch.tensor([x0, 0.0], dtype=torch.float64)
        th = clips.target_history[i][:, :2] - shift
        tf = clips.target_future[i] - shift
        eh, ef = clips.ego_history[i][:, :2] - shift, clips.ego_future[i] - shift
        traj = prediction.samples[i] - shift  # (K, M, Tf, 2)
        cv = cv_all[i] - shift
        xs = torch.cat([th[:, 0], tf[:, 0], eh[:, 0], ef[:, 0]])
        ys = torch.cat([th[:, 1], tf[:, 1], eh[:, 1], ef[:, 1], traj[..., 1].reshape(-1)])
        lo, hi = float(xs.min()) - 10, float(xs.max()) + 10
        if lane_width is None:
            lines = [(-5.25, "-"), (-1.75, "--"), (1.75, "--"), (5.25, "-")]
            y_lo, y_hi = -6.0, 6.0
        else:
            y_lo = math.floor(float(ys.min()) / lane_width - 0.3) * lane_width
            y_hi = min(0.0, math.ceil(float(ys.max()) / lane_width + 0.3) * lane_width) + 0.5
            y_lo -= 0.5
            ks = range(0, int(round(-y_lo / lane_width)) + 1)
            lines = [(-k * lane_width, "-" if k == 0 else "--") for k in ks]
        for yl, ls in lines:
            ax.axhline(yl, color="0.6", lw=0.8, ls=ls)
        for kk in range(clips.neighbour_history.shape[1]):
            m = clips.neighbour_mask[i, kk]
            if m.any():
                nh = clips.neighbour_history[i, kk][m][:, :2] - shift
                ax.plot(nh[:, 0], nh[:, 1], color="0.4", lw=1.5)
        ax.plot(eh[:, 0], eh[:, 1], color="tab:blue", lw=2, label="EV history")
        ax.plot(ef[:, 0], ef[:, 1], color="tab:red", lw=2, label="EV plan")
        ax.plot(th[:, 0], th[:, 1], color="tab:orange", lw=2, label="SV history")
        ax.plot(tf[:, 0], tf[:, 1], color="tab:green", lw=3, label="SV ground truth", zorder=1)
        ax2.axhline(0.0, color="0.6", lw=0.8, label="constant velocity")
        ax2.plot(tt, tf[:, 0] - cv[:, 0], color="tab:green", lw=3, zorder=1, label="ground truth")
        alphas = prediction.alpha[i]
        for kk in range(traj.shape[0]):
            a = float(alphas[kk])
            c = cmap(0.5 if math.isnan(a) else float(norm(min(max(a, a_lo), a_hi))))
            for mm in range(traj.shape[1]):
                ax.plot(
                    traj[kk, mm, :, 0],
                    traj[kk, mm, :, 1],
                    ":",
                    marker=".",
                    ms=2,
                    lw=0.6,
                    color=c,
                    alpha=0.7,
                    zorder=3,
                )
                ax2.plot(
                    tt,
                    traj[kk, mm, :, 0] - cv[:, 0],
                    ":",
                    marker=".",
                    ms=2,
                    lw=0.6,
                    color=c,
                    alpha=0.7,
                    zorder=3,
                )
        ax.plot([float(th[-1, 0])], [float(th[-1, 1])], "o", color="tab:orange", ms=4)
        ax2.set_ylabel("x − x_CV [m]")
        ax2.set_title("longitudinal deviation from constant velocity", fontsize=9)
        ax.set_xlim(lo, hi)
        ax.set_ylim(y_lo, y_hi)
        ax.set_ylabel("y [m]")
        t = f"clip {i}: SV samples coloured by their α draw"
        if alpha_true is not None:
            t += f"; true α = {math.degrees(float(np.asarray(alpha_true)[i])):.0f}°"
        ax.set_title(t, fontsize=9)
    axes[-1, 0].set_xlabel("x − x(SV at origin) [m] (travel toward +x)")
    axes[-1, 1].set_xlabel("time after the prediction origin [s]")
    axes[0, 0].legend(loc="upper left", fontsize=7, ncol=4)
    axes[0, 1].legend(loc="lower left", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    sm = matplotlib.cm.ScalarMappable(
        norm=matplotlib.colors.Normalize(math.degrees(a_lo), math.degrees(a_hi)), cmap=cmap
    )
    fig.tight_layout(rect=(0, 0, 0.92, 1))
    cax = fig.add_axes((0.935, 0.15, 0.012, 0.7))
    fig.colorbar(sm, cax=cax, label="α draw [deg]")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return os.fspath(path)


# ---------------------------------------------------------------------- proper scores, coverage
CHI2_2_90 = 4.605170185988092  # 90 % quantile of chi-square with 2 degrees of freedom


def energy_score(pred, gt) -> float:
    """Mean energy score [m] of trajectory samples pred (N, K, Tf, 2) against gt (N, Tf, 2).

    ``ES = E‖X − y‖ − ½ E‖X − X'‖`` with X, X' independent samples and ‖·‖ the Euclidean norm
    of the whole trajectory (Tf × 2 coordinates, metres) — a strictly proper score of the
    joint predictive law (Gneiting & Raftery 2007); the second term uses the K(K − 1)
    distinct pairs (unbiased). For K = 1 it is the trajectory's error norm. Lower is better.
    """
    pred = _as_k(pred)
    n, k = pred.shape[:2]
    x = pred.reshape(n, k, -1)
    y = torch.as_tensor(gt, dtype=torch.float64).reshape(n, 1, -1)
    t1 = (x - y).norm(dim=-1).mean(1)
    if k == 1:
        return float(t1.mean())
    d = torch.cdist(x, x)  # (N, K, K)
    t2 = d.sum((1, 2)) / (k * (k - 1))
    return float((t1 - 0.5 * t2).mean())


def _kde_bandwidth(x, floor: float):
    """Scott's-rule bandwidth matrix (N, 2, 2) of 2-D samples x (N, K, 2), with a floor."""
    k = x.shape[1]
    d = x - x.mean(1, keepdim=True)
    cov = (d[..., :, None] * d[..., None, :]).sum(1) / max(k - 1, 1)
    eye = torch.eye(2, dtype=x.dtype)
    return cov * k ** (-2.0 / 6.0) + floor**2 * eye


def _kde_logpdf(points, samples, H):
    """log density at points (N, P, 2) of the Gaussian KDE of samples (N, K, 2), bandwidth H."""
    L = torch.linalg.cholesky(H)  # (N, 2, 2)
    diff = points[:, :, None, :] - samples[:, None, :, :]  # (N, P, K, 2)
    z = torch.linalg.solve_triangular(
        L[:, None, None].expand(*diff.shape[:3], 2, 2), diff[..., None], upper=False
    )[..., 0]
    logdet = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (N,)
    lp = -0.5 * (z**2).sum(-1) - math.log(2 * math.pi) - 0.5 * logdet[:, None, None]
    return torch.logsumexp(lp, dim=-1) - math.log(samples.shape[1])


def kde_scores(pred, gt, dt: float = 0.2, horizons=HORIZONS, floor: float = 0.1, level=0.9):
    """Per horizon h [s]: the NLL of the true position under a Gaussian KDE of the K sampled
    positions (Scott's rule, bandwidth floor ``floor`` m; nats, lower is better) and whether
    the truth lies in the KDE's ``level`` highest-density region (its density at the truth is
    at least the (1 − level) quantile of the leave-one-out densities at the samples).

    Returns ``{h: (nll_mean, coverage_fraction)}``; needs K ≥ 3.
    """
    pred = _as_k(pred)
    if pred.shape[1] < 3:
        return {h: (float("nan"), float("nan")) for h in horizons}
    gt = torch.as_tensor(gt, dtype=torch.float64)
    out = {}
    k = pred.shape[1]
    for h in horizons:
        j = int(round(h / dt)) - 1
        if j >= gt.shape[1]:
            continue
        s = pred[:, :, j]
        H = _kde_bandwidth(s, floor)
        lp_y = _kde_logpdf(gt[:, j][:, None], s, H)[:, 0]
        # leave-one-out densities at the samples
        L = torch.linalg.cholesky(H)
        diff = s[:, :, None, :] - s[:, None, :, :]
        z = torch.linalg.solve_triangular(
            L[:, None, None].expand(*diff.shape[:3], 2, 2), diff[..., None], upper=False
        )[..., 0]
        logdet = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        lp = -0.5 * (z**2).sum(-1) - math.log(2 * math.pi) - 0.5 * logdet[:, None, None]
        lp = lp.masked_fill(torch.eye(k, dtype=torch.bool)[None], -math.inf)
        loo = torch.logsumexp(lp, -1) - math.log(k - 1)  # (N, K)
        thr = torch.quantile(loo, 1 - level, dim=1)
        out[h] = (float(-lp_y.mean()), float((lp_y >= thr).double().mean()))
    return out


def full_metrics(pred, gt, dt: float = 0.2) -> dict:
    """minADE/minFDE_K, RMSE@1–5 s (best-of-K and of the sample mean), energy score, and
    per horizon the KDE NLL and 90 % coverage (NaN for K < 3: a point prediction)."""
    pred = _as_k(pred)
    out = trajectory_metrics(pred, gt, dt, "best")
    for h, v in rmse_at(pred.mean(1), gt, dt).items():
        out[f"RMSEmean@{h}s"] = v
    out["ES"] = energy_score(pred, gt)
    for h, (nll, cov) in kde_scores(pred, gt, dt).items():
        out[f"NLL@{h}s"] = nll
        out[f"cov90@{h}s"] = cov
    return out
