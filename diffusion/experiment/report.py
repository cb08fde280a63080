"""The suite's evaluation: every member on the test split, the tables (markdown + CSV), the
claim and the figures."""

from __future__ import annotations

import json
import logging
import math
import os
import time

import numpy as np
import pandas as pd

from .._deprecated import renamed_keyword
from ..evaluate import constant_acceleration, constant_velocity, full_metrics
from ..predict import predict
from ..regressor import regress
from ..train import load_checkpoint, plot_training
from .solvers import FAST_SOLVERS, solver_comparison, solver_configs
from .suite import VARIANTS, _load_reg, scene_subset

__all__ = ["evaluate_suite", "claim", "epistemic_by_sd"]

log = logging.getLogger(__name__)

def epistemic_by_sd(prediction, post_sd, bins: int = 5, horizon_index: int = -1) -> pd.DataFrame:
    """Epistemic share tr(Cov_α E[x|α]) / tr(Cov) at a future step, binned by the quantiles of
    the clips' posterior sd. One row per bin: sd range, mean sd, clips, mean share."""
    epi = prediction.epistemic[:, horizon_index].diagonal(dim1=-2, dim2=-1).sum(-1)
    tot = prediction.total[:, horizon_index].diagonal(dim1=-2, dim2=-1).sum(-1)
    share = (epi / tot.clamp(min=1e-12)).numpy()
    sd = np.asarray(post_sd)
    edges = np.quantile(sd, np.linspace(0, 1, bins + 1))
    which = np.clip(np.searchsorted(edges, sd, side="right") - 1, 0, bins - 1)
    rows = []
    for b in range(bins):
        m = which == b
        rows.append(
            {
                "sd bin [rad]": f"{edges[b]:.3f}–{edges[b + 1]:.3f}",
                "mean sd [rad]": float(sd[m].mean()),
                "clips": int(m.sum()),
                "epistemic share": float(share[m].mean()),
            }
        )
    return pd.DataFrame(rows)


def claim(main: pd.DataFrame, control: str = "No SVO (plan + history)") -> dict:
    """The claim's figures from the main table (rows by ``Model``): the posterior-draw model's
    minADE and energy-score gains over ``control`` [%], the oracle's, whether it beats every
    fixed α, and the share of the control-to-oracle gap it closes."""
    r = main.set_index("Model")
    post, true, ctl = r.loc["Posterior α draws"], r.loc["True-α model (oracle)"], r.loc[control]
    fixed = [m for m in r.index if m.startswith("Fixed α")]

    def closed(col):  # NaN when the oracle is not better than the control (nothing to close)
        den = ctl[col] - true[col]
        return float((ctl[col] - post[col]) / den) if den > 0 else float("nan")

    return {
        "control": control,
        "minADE gain vs control [%]": float(100 * (1 - post["minADE"] / ctl["minADE"])),
        "ES gain vs control [%]": float(100 * (1 - post["ES"] / ctl["ES"])),
        "oracle minADE gain vs control [%]": float(100 * (1 - true["minADE"] / ctl["minADE"])),
        "beats every fixed α (minADE)": bool(
            all(post["minADE"] < r.loc[m, "minADE"] for m in fixed)
        ),
        "beats every fixed α (ES)": bool(all(post["ES"] < r.loc[m, "ES"] for m in fixed)),
        "gap closed (minADE)": closed("minADE"),
        "gap closed (ES)": closed("ES"),
    }


def _md(df: pd.DataFrame, fmt="{:.3f}") -> str:
    cols = list(df.columns)
    f = lambda v: fmt.format(v) if isinstance(v, (float, np.floating)) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join([" --- "] * len(cols)) + "|"]
    lines += ["| " + " | ".join(f(x) for x in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def evaluate_suite(
    out: str,
    splits: dict,
    *,
    k: int = 20,
    solver: str | None = None,
    sample_steps: int = 20,
    ddpm_clips: int = 300,
    epi_k: int = 10,
    epi_m: int = 4,
    seed: int = 0,
    progress: bool = False,
    figures: bool = True,
    eval_clips: int | None = None,
    solver_kw: dict | None = None,
    fast_solvers=None,
    sampler: str | None = None,
    sampler_kw: dict | None = None,
    fast_samplers=None,
) -> dict:
    """Evaluate every trained member found in ``out`` on ``splits["test"]``; write
    ``main_table.md/.csv``, ``claim.json``, ``epistemic.md/.csv``, ``samplers.md/.csv``,
    ``training_curves.png``, ``predictions.png``, ``epistemic.png``. Returns the tables.

    ``solver`` (default "ddim"), ``sample_steps`` and ``solver_kw`` (variance, eta, spacing)
    are the main table's solver; the solver table (``samplers.md``) runs
    :func:`~diffusion.experiment.solvers.solver_configs` (T, ``fast_solvers``, default
    :data:`~diffusion.experiment.solvers.FAST_SOLVERS`) on the first
    ``ddpm_clips`` evaluation clips. ``sampler``, ``sampler_kw``, ``fast_samplers``: the
    deprecated names of ``solver``, ``solver_kw``, ``fast_solvers``. Progress (with
    ``progress``) is logged at INFO level."""
    fn = "evaluate_suite"
    solver = renamed_keyword(fn, "sampler", "solver", sampler, solver, "ddim")
    solver_kw = renamed_keyword(fn, "sampler_kw", "solver_kw", sampler_kw, solver_kw, None)
    fast_solvers = renamed_keyword(
        fn, "fast_samplers", "fast_solvers", fast_samplers, fast_solvers, FAST_SOLVERS
    )
    te = splits["test"]
    # a fixed random subset of whole test scenes (seed SPLIT_SEED, chosen before any result)
    te = scene_subset(te, eval_clips)
    gt = te.clips.target_future
    dt = te.clips.dt
    have = lambda n: os.path.exists(os.path.join(out, f"{n}.pt"))  # noqa: E731
    models = {
        n: load_checkpoint(os.path.join(out, f"{n}.pt")) for n in VARIANTS if have(n) and n != "reg"
    }
    rows, timings, per_clip = [], {}, {}

    def add(name, pred, group):
        pk = pred if pred.dim() == 4 else pred[:, None]
        per_clip[name] = (pk - gt[:, None]).norm(dim=-1).mean(-1).min(1).values.numpy()
        rows.append(
            {
                "Model": name,
                "group": group,
                "K": int(pred.shape[1]) if pred.dim() == 4 else 1,
                **full_metrics(pred, gt, dt),
            }
        )
        if progress:
            log.info("  %s: minADE %.3f  ES %.3f", name, rows[-1]["minADE"], rows[-1]["ES"])

    def samp(model, alpha, kk=k, steps=sample_steps, kind=solver, clips=None, m=1):
        t0 = time.perf_counter()
        p = predict(
            model,
            te.clips if clips is None else clips,
            alpha,
            k=kk,
            m=m,
            solver=kind,
            steps=steps,
            seed=seed,
            **(solver_kw or {}),
        )
        return p, time.perf_counter() - t0

    add("Constant velocity", constant_velocity(te.clips), "baseline")
    add("Constant acceleration", constant_acceleration(te.clips), "baseline")
    if have("reg"):
        add(
            "Regressor (posterior-mean α, plan)",
            regress(_load_reg(os.path.join(out, "reg.pt")), te.clips, te.draws),
            "baseline",
        )
    if "vanilla" in models:
        add(
            "Vanilla DDPM (no SVO, no plan)",
            samp(models["vanilla"], None)[0].trajectories,
            "ablation",
        )
    if "nosvo" in models:
        add("No SVO (plan + history)", samp(models["nosvo"], None)[0].trajectories, "ablation")
    post_pred = None
    if "post" in models:
        post_pred, timings["post"] = samp(models["post"], te.draws)
        add("Posterior α draws", post_pred.trajectories, "ours")
        add("Posterior-mean α", samp(models["post"], te.post_mean)[0].trajectories, "ablation")
        add(
            "Posterior draws, last window only",
            samp(models["post"], te.window_draws)[0].trajectories,
            "ablation",
        )
        for deg in (0, 45, 90):
            add(
                f"Fixed α = {deg}°",
                samp(models["post"], math.radians(deg))[0].trajectories,
                "ablation",
            )
        add(
            "True α into the posterior model",
            samp(models["post"], te.alpha)[0].trajectories,
            "ablation",
        )
    if "noplan" in models:
        add(
            "Posterior α draws, no plan",
            samp(models["noplan"], te.draws)[0].trajectories,
            "ablation",
        )
    if "true" in models:
        add("True-α model (oracle)", samp(models["true"], te.alpha)[0].trajectories, "oracle")
    main = pd.DataFrame(rows)
    tables = {"main": main}
    # where SVO helps: per-clip minADE by true-α bin and whether merger 2 cuts in
    edges = np.linspace(0.0, 3 * math.pi / 4, 4)
    ab = np.clip(np.searchsorted(edges, te.alpha, side="right") - 1, 0, 2)
    keys = [
        n
        for n in (
            "Constant velocity",
            "No SVO (plan + history)",
            "Posterior α draws",
            "Posterior-mean α",
            "True-α model (oracle)",
        )
        if n in per_clip
    ]
    brows = []
    for b in range(3):
        for mg in (True, False):
            m = (ab == b) & (te.merge2 == mg)
            if m.any():
                brows.append(
                    {
                        "true α [deg]": f"{math.degrees(edges[b]):.0f}–{math.degrees(edges[b + 1]):.0f}",
                        "merger 2 cuts in": bool(mg),
                        "clips": int(m.sum()),
                        **{n: float(per_clip[n][m].mean()) for n in keys},
                    }
                )
    tables["by_alpha"] = pd.DataFrame(brows)
    with open(os.path.join(out, "by_alpha.md"), "w") as f:
        f.write("### minADE by true α and outcome\n\n" + _md(tables["by_alpha"]) + "\n")
    note = (
        f"{len(te)} held-out clips ({len(set(te.scene.tolist()))} scenes), K = {k}, "
        f"{solver.upper()} {sample_steps} steps; metres, NLL in nats; ES: energy score of "
        "the whole 5 s trajectory; cov90: fraction of true positions in the KDE's 90 % "
        "highest-density region (K = 20 KDE reads ~0.86 on a calibrated Gaussian)."
    )
    cols_main = (
        ["Model", "K", "minADE", "minFDE", "ES"]
        + [f"NLL@{h}s" for h in (1, 3, 5)]
        + [f"cov90@{h}s" for h in (1, 2, 3, 4, 5)]
    )
    cols_rmse = (
        ["Model"] + [f"RMSE@{h}s" for h in (1, 2, 3, 4, 5)] + [f"RMSEmean@{h}s" for h in (1, 3, 5)]
    )
    with open(os.path.join(out, "main_table.md"), "w") as f:
        f.write(
            "### Held-out two-interaction clips\n\n"
            + _md(main[cols_main])
            + "\n\n"
            + _md(main[cols_rmse])
            + "\n\n"
            + note
            + "\n"
        )
    main.to_csv(os.path.join(out, "main_table.csv"), index=False)
    if {"post", "true", "nosvo"} <= set(models):
        c = claim(main)
        if "vanilla" in models:
            c["vs paper vanilla"] = claim(main, "Vanilla DDPM (no SVO, no plan)")
        tables["claim"] = c
        with open(os.path.join(out, "claim.json"), "w") as f:
            json.dump(c, f, indent=1)
    if "post" in models:
        # epistemic share vs posterior sd (K α draws × M samples)
        pe, _ = samp(models["post"], te.draws, kk=epi_k, m=epi_m)
        ep = epistemic_by_sd(pe, te.post_sd)
        ep5 = ep.copy()
        ep3 = epistemic_by_sd(pe, te.post_sd, horizon_index=int(round(3 / dt)) - 1)
        ep5["share @3 s"] = ep3["epistemic share"]
        ep5 = ep5.rename(columns={"epistemic share": "share @5 s"})
        tables["epistemic"] = ep5
        with open(os.path.join(out, "epistemic.md"), "w") as f:
            f.write(
                f"### Epistemic share of the predictive variance by posterior sd "
                f"(K = {epi_k} α draws × M = {epi_m})\n\n" + _md(ep5) + "\n"
            )
        ep5.to_csv(os.path.join(out, "epistemic.csv"), index=False)
        # the solvers side by side on the first ddpm_clips test clips (same α draws)
        sub = te[np.arange(min(ddpm_clips, len(te)))]
        T = models["post"].config.steps
        sm = solver_comparison(
            models["post"], sub, solver_configs(T, fast_solvers), k=k, seed=seed
        )
        tables["samplers"] = sm
        with open(os.path.join(out, "samplers.md"), "w") as f:
            f.write(
                f"### Samplers side by side, posterior-draw model, {len(sub)} test clips, "
                f"K = {k}, one thread\n\n" + _md(sm.drop(columns=["kind", "options"])) + "\n"
            )
        sm.to_csv(os.path.join(out, "samplers.csv"), index=False)
    if figures:
        _figures(out, te, post_pred, tables)
    return tables


def _figures(out, te, post_pred, tables):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    curves = {}
    for n in VARIANTS:
        p = os.path.join(out, f"{n}-curve.json")
        if os.path.exists(p):
            with open(p) as f:
                curves[n] = json.load(f)
    if curves:
        plot_training(curves, os.path.join(out, "training_curves.png"))
    if post_pred is not None:
        from ..evaluate import plot_predictions

        idx = []
        for lo, hi in ((0, 0.4), (0.9, 1.4), (1.8, 2.4)):
            hit = np.flatnonzero((te.alpha >= lo) & (te.alpha < hi) & te.merge2)
            if len(hit):
                idx.append(int(hit[0]))
        plot_predictions(
            te.clips,
            post_pred,
            os.path.join(out, "predictions.png"),
            indices=idx,
            lane_width=3.7,
            alpha_range=(0.0, 3 * math.pi / 4),
            alpha_true=te.alpha,
            title="posterior-α-draw model on held-out second meetings",
        )
    if "epistemic" in tables:
        ep = tables["epistemic"]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.plot(ep["mean sd [rad]"], ep["share @5 s"], "o-", label="+5 s")
        ax.plot(ep["mean sd [rad]"], ep["share @3 s"], "s-", label="+3 s")
        ax.set_xlabel("posterior sd of α [rad] (bin mean)")
        ax.set_ylabel("epistemic share of variance")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(out, "epistemic.png"), dpi=110)
        plt.close(fig)
