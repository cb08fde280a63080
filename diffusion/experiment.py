"""Issue 15: does SVO help prediction? Train the model suite on two-interaction clips and
evaluate it on held-out scenes.

Data: :func:`svo_infer.sim.interactions.interaction_dataset` (the target's SVO posterior from
its whole track up to the origin, which contains an earlier meeting; known α and β), split
7:1:2 by scene and target with :func:`svo_infer.data.split` (seed 7; never tuned).

Suite (one :func:`diffusion.train.train` each, validation loss on the validation split, early
stopping, the best EMA weights kept; the same size, schedule and optimiser):

========== ===================================================================
``post``    SVO from the posterior draws + ego plan + history (the full model)
``true``    SVO = the true α + plan + history (the oracle)
``nosvo``   no SVO + plan + history (the like-for-like control)
``vanilla`` no SVO, no plan (the paper's "vanilla DDPM")
``noplan``  SVO posterior draws, no plan
``reg``     deterministic regressor (:mod:`diffusion.regressor`), posterior-mean α + plan
========== ===================================================================

:func:`evaluate_suite` writes the tables (markdown + CSV) and figures into the suite folder
and returns them; :func:`claim` computes the issue's targets from the main table.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pandas as pd
import torch

from .evaluate import constant_acceleration, constant_velocity, full_metrics
from .model import DiffusionConfig
from .predict import predict
from .regressor import Regressor, RegressorResult, regress, train_regressor
from .train import TrainConfig, load_checkpoint, plot_training, save_checkpoint, train

__all__ = [
    "SIZES",
    "VARIANTS",
    "load_data",
    "train_variant",
    "evaluate_suite",
    "claim",
    "epistemic_by_sd",
    "scene_subset",
    "sampler_label",
    "sampler_configs",
    "sampler_comparison",
    "FAST_SAMPLERS",
]

SIZES = {
    "paper": {},  # channels 64-128-256-512, hidden 64 (Table I)
    "small": {"channels": (16, 32, 32, 64), "hidden_dim": 32},
    "tiny": {"channels": (8, 16, 16, 32), "hidden_dim": 16, "cond_dim": 32, "svo_dim": 8},
}
VARIANTS = {
    "post": {"use_svo": True, "use_plan": True, "alpha": "draws"},
    "true": {"use_svo": True, "use_plan": True, "alpha": "true"},
    "nosvo": {"use_svo": False, "use_plan": True},
    "vanilla": {"use_svo": False, "use_plan": False},
    "noplan": {"use_svo": True, "use_plan": False, "alpha": "draws"},
    "reg": {"use_svo": True, "use_plan": True, "alpha": "draws", "regressor": True},
}
SPLIT_SEED = 7

FAST_SAMPLERS = (
    {"kind": "ddpm", "variance": "posterior", "spacing": "time"},
    {"kind": "ddim", "eta": 0.5, "spacing": "logsnr"},
    {"kind": "dpmpp2m", "spacing": "time"},
    {"kind": "dpmpp2m-sde", "spacing": "time"},
)
"""One setting per few-step sampler family for the comparison table (run at T/5 and T/10
steps): respaced ancestral DDPM with the posterior variance (stochastic), DDIM η = 0.5 with
log-SNR spacing (stochastic), DPM-Solver++(2M) (deterministic), SDE-DPM-Solver++(2M)
(stochastic), time spacing unless said. Each is its family's lowest validation minADE at
T/5 = 40 steps for the issue-15 posterior-draw model (240 validation clips, K = 20;
``scripts/issue15_samplers.py``, docs/issue15/samplers.md); the test split played no part."""


def scene_subset(part, n: int | None, seed: int = SPLIT_SEED):
    """A fixed random subset of whole scenes of ``part`` (an InteractionData) with about ``n``
    clips: scenes in a seeded random order, kept until the count first reaches ``n``
    (``n`` None or ≥ len: the whole part). This is ``--eval-clips``' rule."""
    if n is None or n >= len(part):
        return part
    scenes = np.unique(part.scene)
    order = np.random.default_rng(seed).permutation(scenes)
    counts = np.array([(part.scene == s).sum() for s in order])
    keep = set(order[: int(np.searchsorted(np.cumsum(counts), n) + 1)].tolist())
    return part[np.flatnonzero([s in keep for s in part.scene])]


def sampler_label(cfg: dict) -> str:
    """A name for a sampler setting ``{"kind", "steps", ...}`` that says what it is."""
    kind, sp = cfg["kind"], cfg.get("spacing", "time")
    space = "" if sp == "time" else ", log-SNR spacing"
    if kind == "ddpm":
        var = "σ²=β̃" if cfg.get("variance", "beta") == "posterior" else "σ²=β"
        full = cfg.get("steps") is None or cfg.get("full", False)
        return f"DDPM{'' if full else ' respaced'} ({var}{space}; stochastic)"
    if kind == "ddim":
        eta = float(cfg.get("eta", 0.0))
        return f"DDIM (η={eta:g}{space}; {'stochastic' if eta > 0 else 'deterministic'})"
    if kind == "dpmpp2m":
        return f"DPM-Solver++(2M) ({space[2:] + '; ' if space else ''}deterministic)"
    if kind == "dpmpp2m-sde":
        return f"SDE-DPM-Solver++(2M) ({space[2:] + '; ' if space else ''}stochastic)"
    raise ValueError(f"unknown sampler kind {kind!r}")


def sampler_configs(T: int, fast=FAST_SAMPLERS, divisors=(5, 10)) -> list[dict]:
    """The comparison's settings: DDPM at T, DDIM (η = 0) at T/5 and T/10 (the reference),
    then every ``fast`` setting at T/d for each divisor d (an η = 0 time-spaced DDIM in
    ``fast`` is not repeated)."""
    ref = {"kind": "ddim", "eta": 0.0, "spacing": "time"}
    out = [{"kind": "ddpm", "steps": T, "variance": "beta", "spacing": "time", "full": True}]
    out += [{**ref, "steps": max(1, T // d)} for d in divisors]
    for d in divisors:
        for f in fast:
            c = {**f, "steps": max(1, T // d)}
            if not (c["kind"] == "ddim" and c.get("eta", 0.0) == 0 and c["spacing"] == "time"):
                out.append(c)
    return out


def sampler_comparison(
    model, part, configs, *, k: int = 20, seed: int = 0, ci: float = 0.9, n_boot: int = 2000
) -> pd.DataFrame:
    """Run each sampler setting on the same clips and α draws (``seed``; the α draws come
    first from the generator, so they are the same for every sampler) in this process.

    ``model``: a Predictor; ``part``: InteractionData (``.clips``, ``.draws``); ``configs``:
    dicts with ``kind``, ``steps`` and the sampler options (``variance``, ``eta``,
    ``spacing``). One row per setting: sampler (label), kind, steps, options, wall and CPU
    seconds, trajectories/s (wall), minADE, minFDE, energy score, cov90 at 3 and 5 s, and
    minADE and speed relative to the first row (the DDPM reference), and a paired bootstrap
    ``ci`` interval of the minADE ratio over clips (``n_boot`` resamples of the clips, seed 0;
    it holds the clips' sampling variability, not the samplers' own noise). Positions in metres.
    """
    gt, dt = part.clips.target_future, part.clips.dt
    rows, per_clip = [], []
    for c in configs:
        t0, c0 = time.perf_counter(), time.process_time()
        p = predict(
            model,
            part.clips,
            part.draws,
            k=k,
            sampler=c["kind"],
            steps=c["steps"],
            variance=c.get("variance", "beta"),
            eta=c.get("eta", 0.0),
            spacing=c.get("spacing", "time"),
            seed=seed,
        )
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        fm = full_metrics(p.trajectories, gt, dt)
        per_clip.append((p.trajectories - gt[:, None]).norm(dim=-1).mean(-1).min(1).values)
        rows.append(
            {
                "sampler": sampler_label(c),
                "kind": c["kind"],
                "steps": int(c["steps"]),
                "options": ", ".join(
                    f"{o}={c[o]}" for o in ("variance", "eta", "spacing") if o in c
                ),
                "wall [s]": wall,
                "CPU [s]": cpu,
                "trajectories/s": len(part) * k / wall,
                "minADE": fm["minADE"],
                "minFDE": fm["minFDE"],
                "ES": fm["ES"],
                "cov90@3s": fm.get("cov90@3s", float("nan")),
                "cov90@5s": fm.get("cov90@5s", float("nan")),
            }
        )
    sm = pd.DataFrame(rows)
    sm["minADE vs DDPM"] = sm["minADE"] / sm["minADE"].iloc[0]
    idx = torch.randint(
        0, len(part), (n_boot, len(part)), generator=torch.Generator().manual_seed(0)
    )
    ref = per_clip[0][idx].mean(1)
    q = torch.tensor([(1 - ci) / 2, (1 + ci) / 2], dtype=torch.float64)
    lo_hi = [torch.quantile((pc[idx].mean(1) / ref).double(), q).tolist() for pc in per_clip]
    sm["ratio CI lo"] = [v[0] for v in lo_hi]
    sm["ratio CI hi"] = [v[1] for v in lo_hi]
    sm["speed vs DDPM"] = sm["trajectories/s"] / sm["trajectories/s"].iloc[0]
    return sm


def load_data(
    n_scenes: int = 3800,
    seed: int = 0,
    *,
    cache_dir=None,
    client=None,
    progress: bool = False,
    **kw,
):
    """The data set and its 7:1:2 split by scene/target (seed :data:`SPLIT_SEED`):
    ``(data, {"train": ..., "val": ..., "test": ...})`` (InteractionData each)."""
    from svo_infer import split
    from svo_infer.sim import interaction_dataset

    data = interaction_dataset(
        n_scenes, seed, cache_dir=cache_dir, client=client, progress=progress, **kw
    )
    parts = split(data.clips, (0.7, 0.1, 0.2), seed=SPLIT_SEED)
    return data, {
        k: data[data.index_of(p)] for k, p in zip(("train", "val", "test"), parts, strict=True)
    }


def _alpha(part, how):
    return {"draws": part.draws, "true": part.alpha, "mean": part.post_mean}[how]


def train_variant(
    name: str,
    splits: dict,
    out: str,
    *,
    size: str = "small",
    steps: int = 200,
    iterations: int = 20000,
    batch_size: int = 256,
    lr: float = 1e-3,
    ema: float = 0.999,
    val_every: int = 250,
    patience: int = 8,
    device: str = "cpu",
    seed: int = 0,
    progress: bool = False,
    max_seconds: float | None = None,
) -> dict:
    """Train one suite member and write ``out/NAME.pt`` and ``out/NAME-curve.json``
    (losses, validation losses, kept iteration, wall time, iterations/s). Returns the curve
    dict."""
    v = VARIANTS[name]
    os.makedirs(out, exist_ok=True)
    cfg = DiffusionConfig(steps=steps, use_svo=v["use_svo"], use_plan=v["use_plan"], **SIZES[size])
    tr, va = splits["train"], splits["val"]
    a_tr = _alpha(tr, v["alpha"]) if v["use_svo"] else None
    a_va = _alpha(va, v["alpha"]) if v["use_svo"] else None
    if v.get("regressor"):
        res = train_regressor(
            tr.clips,
            a_tr,
            cfg,
            val_clips=va.clips,
            val_alpha=a_va,
            iterations=iterations,
            batch_size=batch_size,
            lr=lr,
            val_every=val_every,
            patience=patience,
            seed=seed,
            device=device,
            progress=progress,
            max_seconds=max_seconds,
        )
        torch.save(
            {"config": cfg.to_dict(), "state_dict": res.model.state_dict(), "stats": res.stats},
            os.path.join(out, f"{name}.pt"),
        )
    else:
        tc = TrainConfig(
            iterations=iterations,
            batch_size=batch_size,
            lr=lr,
            ema_decay=ema,
            curriculum=(max(1, steps // 2), steps),
            seed=seed,
            progress=progress,
            val_every=val_every,
            patience=patience,
            device=device,
            max_seconds=max_seconds,
        )
        res = train(tr.clips, a_tr, cfg, tc, val_clips=va.clips, val_alpha=a_va)
        save_checkpoint(os.path.join(out, f"{name}.pt"), res)
    curve = {
        "name": name,
        "size": size,
        "losses": [float(x) for x in res.losses],
        "val_losses": [[int(i), float(x)] for i, x in res.val_losses],
        "best_iteration": res.best_iteration,
        "iterations_run": len(res.losses),
        "stopped_early": bool(
            getattr(
                res,
                "stopped_early",
                len(res.losses) < iterations and (max_seconds is None or res.seconds < max_seconds),
            )
        ),
        "max_seconds": max_seconds,
        "seconds": res.seconds,
        "it_per_s": len(res.losses) / max(res.seconds, 1e-9),
        "batch_size": batch_size,
        "train_clips": len(tr),
        "val_clips": len(va),
    }
    with open(os.path.join(out, f"{name}-curve.json"), "w") as f:
        json.dump(curve, f)
    return curve


def _load_reg(path):
    ck = torch.load(path, weights_only=True)
    m = Regressor(DiffusionConfig.from_dict(ck["config"]))
    m.load_state_dict(ck["state_dict"])
    return RegressorResult(m.eval(), dict(ck["stats"]), [])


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
    """The issue's targets from the main table (rows by ``Model``)."""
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
    sampler: str = "ddim",
    sample_steps: int = 20,
    ddpm_clips: int = 300,
    epi_k: int = 10,
    epi_m: int = 4,
    seed: int = 0,
    progress: bool = False,
    figures: bool = True,
    eval_clips: int | None = None,
    sampler_kw: dict | None = None,
    fast_samplers=FAST_SAMPLERS,
) -> dict:
    """Evaluate every trained member found in ``out`` on ``splits["test"]``; write
    ``main_table.md/.csv``, ``claim.json``, ``epistemic.md/.csv``, ``samplers.md/.csv``,
    ``training_curves.png``, ``predictions.png``, ``epistemic.png``. Returns the tables.

    ``sampler``/``sample_steps``/``sampler_kw`` (variance, eta, spacing) are the main table's
    sampler; the sampler table runs :func:`sampler_configs` (T, ``fast_samplers``) on the first
    ``ddpm_clips`` evaluation clips."""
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
            print(f"  {name}: minADE {rows[-1]['minADE']:.3f}  ES {rows[-1]['ES']:.3f}", flush=True)

    def samp(model, alpha, kk=k, steps=sample_steps, kind=sampler, clips=None, m=1):
        t0 = time.perf_counter()
        p = predict(
            model,
            te.clips if clips is None else clips,
            alpha,
            k=kk,
            m=m,
            sampler=kind,
            steps=steps,
            seed=seed,
            **(sampler_kw or {}),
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
        f"{sampler.upper()} {sample_steps} steps; metres, NLL in nats; ES: energy score of "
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
        # the samplers side by side on the first ddpm_clips test clips (same α draws)
        sub = te[np.arange(min(ddpm_clips, len(te)))]
        T = models["post"].config.steps
        sm = sampler_comparison(
            models["post"], sub, sampler_configs(T, fast_samplers), k=k, seed=seed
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
        from .evaluate import plot_predictions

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
