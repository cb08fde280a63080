"""Dataset-scale SVO estimation: planned, chunked, batched, resumable, optionally on Dask.

:func:`estimate_dataset` turns a list of track files into one table with one row per window::

    out/
      manifest.json           the plan (sources with size, mtime, sha256; parameters; chunks)
                              and which chunks are done
      windows/s000.npz        each source's windows, built once when planning
                              (:meth:`Windows.save <svo_infer.data.Windows.save>`, no pickles)
      chunks/c00000.parquet   one summary row per window of the chunk
      chunks/c00000.nc        the chunk's ArviZ InferenceData
      summary.parquet, .csv   every chunk's rows, in plan order

Stages
------
1. **Validate and plan** every source before any estimation: read (NGSIM / HighD / ``.mat``),
   resample to 5 Hz, build the windows of every vehicle (vehicles shorter than one window are
   counted per source), check they are finite, spill them to ``windows/`` and cut them into
   chunks of at most ``chunk_size`` consecutive windows of one source. An output directory
   whose spills are missing is re-planned (the windows rebuilt from the sources, whose
   fingerprints the manifest checked), keeping the chunks already finished when the rebuilt
   plan is the same. Directories of manifest version 1 (whose spills were ``.pt`` pickles,
   never read now) are refused by the version check. A bad source raises
   :class:`~svo_infer.data.DataError` naming the file (``skip_bad=True``: reported, skipped).
2. **Estimate** each chunk as one batched :func:`svo_infer.estimate` call (one plate), with a
   seed derived from ``seed`` and the chunk id only (results do not depend on the order or
   the worker). In-process by default; with ``client=`` a ``dask.distributed.Client`` one task
   per chunk. The chunk's windows are *shipped* to the worker (sliced on the driver from the
   spilled source windows; at most ``2 × workers`` chunks in flight, so driver memory stays
   bounded by one source plus those chunks); the worker returns the summary table and the
   NetCDF bytes, and the **driver** writes them, so no shared filesystem is needed.
3. Every file is written atomically (temporary file in the same directory, then
   ``os.replace``), the manifest after each finished chunk: a crash leaves finished chunks and
   no partial file; a rerun skips them. A rerun into a directory whose plan differs (other
   files or file contents, other parameters) is refused.
4. **Concatenate** the chunk tables into ``summary.parquet`` (+ ``summary.csv``).
"""

from __future__ import annotations

import datetime
import hashlib
import json
import logging
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from svo_infer.data import DataError, Windows, read_tracks, resample
from svo_infer.data import windows as build_windows
from svo_infer.data.files import atomic_write

__all__ = ["estimate_dataset", "local_client", "MANIFEST_VERSION"]

MANIFEST_VERSION = 2  # 2: sampler objects and likelihood specs in the plan

logger = logging.getLogger(__name__)

# ---------------------------------------------------------------------------------- writes
def _write_bytes(path, data: bytes):
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def _write_json(path, obj):
    _write_bytes(path, (json.dumps(obj, indent=1, sort_keys=False, default=str) + "\n").encode())


# ---------------------------------------------------------------------------------- planning
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _companions(path: Path):
    """HighD meta files that the tracks file is read with (part of the fingerprint)."""
    if path.name.endswith("_tracks.csv"):
        prefix = path.name[: -len("_tracks.csv")]
        return [p for p in (path.with_name(f"{prefix}_tracksMeta.csv"),
                            path.with_name(f"{prefix}_recordingMeta.csv")) if p.exists()]
    return []


def _windows_hash(w: Windows) -> str:
    h = hashlib.sha256()
    for name in ("states", "actions", "initial_accel", "neighbours", "neighbour_mask", "neighbour_size",
                 "ego_size", "desired_speed"):
        h.update(getattr(w, name).contiguous().numpy().tobytes())
    for name in w._meta_fields:
        h.update(np.asarray(getattr(w, name)).astype(str).tobytes())
    return h.hexdigest()


def _fingerprint(src):
    """JSON-able identity of a source: a file (path, size, mtime, sha256 of it and its HighD
    meta files) or an in-memory :class:`Windows` (content hash)."""
    if isinstance(src, Windows):
        return {"path": None, "name": "<windows>", "kind": "windows", "size": len(src),
                "sha256": _windows_hash(src)}
    path = Path(src)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    if path.is_dir():
        raise DataError(f"{path}: is a directory; give the track files (e.g. data/*_tracks.csv)")
    st = path.stat()
    h = hashlib.sha256(_sha256(path).encode())
    for c in _companions(path):
        h.update(_sha256(c).encode())
    return {"path": str(path.resolve()), "name": path.name, "kind": "file", "size": st.st_size,
            "mtime": datetime.datetime.fromtimestamp(st.st_mtime, datetime.timezone.utc).isoformat(),
            "sha256": h.hexdigest()}


def _load_windows(src, window, stride):
    """Windows of every vehicle of one source; DataError naming the source on any problem."""
    name = "<windows>" if isinstance(src, Windows) else str(src)
    try:
        if isinstance(src, Windows):
            wins, n_vehicles, too_short = src, len({(r, v) for r, v in zip(src.recording, src.vehicle_id, strict=True)}), 0
        else:
            tracks = read_tracks(src)
            if abs(float(tracks.attrs.get("frame_rate", 5.0)) - 5.0) > 1e-9:
                tracks = resample(tracks, hz=5.0)
            n_vehicles = int(tracks.groupby(["recording", "vehicle_id"]).ngroups)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # too-short vehicles are counted below instead
                wins = build_windows(tracks, length=window, stride=stride)
            too_short = int(wins.report.get("vehicles_too_short", 0))
    except DataError as e:
        msg = str(e)
        raise DataError(msg if name in msg else f"{name}: {msg}") from e
    except (ValueError, KeyError, OSError, pd.errors.ParserError) as e:
        raise DataError(f"{name}: cannot be read ({type(e).__name__}: {e})") from e
    bad = ~torch.isfinite(wins.states).flatten(1).all(1) | ~torch.isfinite(wins.actions).flatten(1).all(1)
    bad |= ~torch.isfinite(wins.desired_speed)
    if bad.any():
        ids = [wins.ids()[i] for i in torch.nonzero(bad)[:, 0][:5].tolist()]
        raise DataError(f"{name}: {int(bad.sum())} window(s) have NaN or infinite states/actions "
                        f"(e.g. {', '.join(ids)})")
    return wins, {"windows": len(wins), "vehicles": n_vehicles, "vehicles_too_short": too_short}


def _jsonable(v):
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, torch.Tensor):
        return v.tolist()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return repr(v)


def _resolve_reward(reward):
    if reward is None:
        return None
    if isinstance(reward, (str, os.PathLike)):
        from svo_infer.model.reward import RewardModel

        return RewardModel.load(reward)
    return reward


def chunk_seed(seed: int, chunk_id: str) -> int:
    """Seed of a chunk: a hash of the run's ``seed`` and the chunk id (order-independent)."""
    return int.from_bytes(hashlib.sha256(f"{int(seed)}/{chunk_id}".encode()).digest()[:4], "little") & 0x7FFFFFFF


def _params(length, stride, chunk_size, seed, job):
    prior = job["prior"]
    return {"length": int(length), "stride": int(stride), "chunk_size": int(chunk_size), "seed": int(seed),
            "sampler": _jsonable(job["sampler"].to_dict()), "likelihood": _jsonable(job["likelihood"].to_dict()),
            "prior": [float(prior.loc), float(prior.scale), float(prior.low), float(prior.high)]}


def _plan_differences(old, new) -> list[str]:
    diffs = []
    for k in sorted(set(old["params"]) | set(new["params"])):
        if old["params"].get(k) != new["params"].get(k):
            diffs.append(f"parameter {k}: {old['params'].get(k)!r} there, {new['params'].get(k)!r} now")
    o = [(s["name"], s["sha256"]) for s in old["sources"]]
    n = [(s["name"], s["sha256"]) for s in new["sources"]]
    if o != n:
        on, nn = [s[0] for s in o], [s[0] for s in n]
        if on != nn:
            diffs.append(f"sources: {on} there, {nn} now")
        else:
            changed = [a[0] for a, b in zip(o, n, strict=True) if a != b]
            diffs.append(f"content of {', '.join(changed)} changed since the plan was made")
    return diffs


# ---------------------------------------------------------------------------------- execution
def _estimate_chunk(wins, chunk_id, job, seed, torch_threads=None):
    """One batched :func:`estimate` over a chunk's windows → (summary table, NetCDF bytes).

    ``job``: {"sampler", "likelihood", "prior"}. Runs in-process or as a Dask task (then
    ``torch_threads`` is applied first)."""
    from svo_infer.infer.estimate import estimate

    if torch_threads:
        torch.set_num_threads(int(torch_threads))
    post = estimate(wins, prior=job["prior"], likelihood=job["likelihood"], sampler=job["sampler"],
                    seed=chunk_seed(seed, chunk_id), progress=False, warn=False)
    table = post.summary()
    table.insert(0, "chunk", chunk_id)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "idata.nc"
        post.idata.to_netcdf(str(p))
        nc = p.read_bytes()
    return table, nc


def _finish_chunk(out: Path, manifest: dict, chunk: dict, table: pd.DataFrame, nc: bytes, source_name: str):
    table = table.copy()
    table.insert(1, "source", source_name)
    table.insert(2, "window_index", np.arange(chunk["start"], chunk["stop"]))
    cdir = out / "chunks"
    atomic_write(cdir / f"{chunk['id']}.parquet", lambda tmp: table.to_parquet(tmp, index=False))
    _write_bytes(cdir / f"{chunk['id']}.nc", nc)
    manifest["done"][chunk["id"]] = {"rows": len(table),
                                     "finished": datetime.datetime.now(datetime.timezone.utc).isoformat()}
    _write_json(out / "manifest.json", manifest)


class _SourceCache:
    """The spilled windows of one source at a time (driver memory: one source)."""

    def __init__(self, out):
        self.out, self.key, self.wins = out, None, None

    def get(self, idx):
        if self.key != idx:
            self.wins = Windows.load(_spill_path(self.out, idx))
            self.key = idx
        return self.wins


def _spill_path(out: Path, idx: int) -> Path:
    """Where source ``idx``'s windows are spilled (:meth:`Windows.save`)."""
    return Path(out) / "windows" / f"s{idx:03d}.npz"


def _worker_threads(client):
    info = client.scheduler_info()
    workers = info.get("workers", {})
    return len(workers), {addr: int(w.get("nthreads", 1)) for addr, w in workers.items()}


def _set_torch_threads(n):
    torch.set_num_threads(int(n))
    return torch.get_num_threads()


def _run_with_client(client, todo, cache, plan, out, manifest, job, seed,
                     threads_per_worker, progress, names):
    from dask.distributed import as_completed
    from tqdm.auto import tqdm

    n_workers, nthreads = _worker_threads(client)
    if n_workers == 0:
        raise RuntimeError("estimate_dataset: the Dask client has no workers")
    threads = threads_per_worker or max(min(nthreads.values()), 1)
    driver_threads = torch.get_num_threads()  # in-process workers (processes=False) share it
    client.run(_set_torch_threads, threads)
    dashboard = getattr(client, "dashboard_link", None) or "n/a"
    logger.info("%d chunk(s) on %d Dask worker(s); dashboard %s", len(todo), n_workers, dashboard)
    max_in_flight = 2 * sum(nthreads.values())
    chunks = {c["id"]: c for c in plan["chunks"]}
    pending = list(todo)
    bar = tqdm(total=len(todo), desc="chunks", unit="chunk", disable=not progress)
    bar.set_postfix_str(f"{n_workers} Dask worker(s), dashboard {dashboard}", refresh=False)
    ac = as_completed()

    def submit_next():
        c = pending.pop(0)
        w = cache.get(c["source"])[c["start"]:c["stop"]]
        fut = client.submit(_estimate_chunk, w, c["id"], job, seed, threads,
                            key=f"svo-chunk-{plan['plan_id'][:12]}-{c['id']}", pure=False)
        ac.add(fut)

    for _ in range(min(max_in_flight, len(pending))):
        submit_next()
    try:
        for fut in ac:
            cid = fut.key.rsplit("-", 1)[-1]
            table, nc = fut.result()
            fut.release()
            c = chunks[cid]
            _finish_chunk(out, manifest, c, table, nc, names[c["source"]])
            bar.update(1)
            if pending:
                submit_next()
    finally:
        bar.close()
        torch.set_num_threads(driver_threads)


# ---------------------------------------------------------------------------------- API
def estimate_dataset(sources, out, *, length: int = 15, stride: int = 5, chunk_size: int = 512,
                     prior=None, reward=None, likelihood=None, sampler="grid", seed: int = 0,
                     progress: bool = True, client=None, skip_bad: bool = False,
                     threads_per_worker: int | None = None) -> pd.DataFrame:
    """SVO posterior summaries of every window of every vehicle in ``sources``.

    Parameters
    ----------
    sources : path, or list of paths (NGSIM ``.txt``/``.csv``, HighD ``NN_tracks.csv``, ``.mat``)
        and/or in-memory :class:`~svo_infer.data.Windows`.
    out : directory for the manifest, per-chunk results and the final table (created).
    length, stride : frames per window at 5 Hz and the step between window starts.
    chunk_size : windows per chunk (one batched ``estimate`` each; memory ~ chunk_size).
    prior : scalar TruncatedNormal (default :func:`~svo_infer.model.priors.default_prior`).
    reward : RewardModel or a path to its JSON; shorthand for ``likelihood=LikelihoodSpec(reward=...)``.
    likelihood : :class:`~svo_infer.model.likelihood.LikelihoodSpec` (default: default weights).
    sampler : :class:`~svo_infer.infer.samplers.Sampler` or its name (default ``"grid"``); its
        configuration is part of the plan in the manifest.
    seed : base seed; chunk ``cNNNNN`` uses :func:`chunk_seed` (seed, id).
    progress : tqdm over chunks (and the Dask dashboard link); False silences.
    client : ``dask.distributed.Client``, optional — one task per chunk on its workers
        (see :func:`local_client`); in-process when omitted.
    skip_bad : report (log, and return in ``result.attrs["skipped"]``) and skip sources that
        cannot be read, instead of raising :class:`DataError` before any work.
    threads_per_worker : torch threads set on each Dask worker (default: its Dask thread count).

    Returns
    -------
    DataFrame, one row per window in plan order: chunk, source, window_index, recording,
    vehicle_id, start_frame, end_frame, t_end, mean, sd, hdi_low, hdi_high, ..., r_hat,
    ess_bulk, ess_tail, mcse_mean, divergences. ``attrs``: ``out``, ``skipped`` (list of
    {source, error}), ``sources`` (per-source counts incl. ``vehicles_too_short``),
    ``computed`` / ``reused`` chunk counts.
    """
    from tqdm.auto import tqdm

    from svo_infer.infer.samplers import as_sampler
    from svo_infer.model.likelihood import as_spec
    from svo_infer.model.priors import as_prior

    job = {"sampler": as_sampler(sampler, "estimate_dataset"),
           "likelihood": as_spec(likelihood, _resolve_reward(reward), "estimate_dataset"),
           "prior": as_prior(prior, scalar=True, where="estimate_dataset")}
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be ≥ 1, found {chunk_size}")
    if int(stride) < 1:
        raise ValueError(f"stride must be ≥ 1, found {stride}")
    if isinstance(sources, (str, os.PathLike, Windows)):
        sources = [sources]
    sources = list(sources)
    if not sources:
        raise ValueError("estimate_dataset: no sources given")
    out = Path(out)
    params = _params(length, stride, chunk_size, seed, job)

    # 1. fingerprint every source (cheap) and compare with an existing plan
    skipped, fps = [], []
    for src in sources:
        try:
            fps.append((src, _fingerprint(src)))
        except DataError as e:
            if not skip_bad:
                raise
            skipped.append({"source": str(src), "error": str(e)})
    mpath = out / "manifest.json"
    old = json.loads(mpath.read_text()) if mpath.exists() else None
    if old is not None and old.get("version") != MANIFEST_VERSION:
        raise ValueError(f"{out}: manifest version {old.get('version')} is not {MANIFEST_VERSION}; "
                         f"use a new --out directory")
    manifest = None
    if old is not None:
        probe_good = [f for _, f in fps if f["sha256"] not in {s["sha256"] for s in old.get("skipped_sources", [])}]
        probe = {"params": params, "sources": probe_good}
        diffs = _plan_differences(old, probe)
        if diffs:
            raise ValueError(f"{out} holds the results of a different plan ({'; '.join(diffs)}); "
                             f"refusing to resume into it: use another --out directory or delete it")
        spilled = all(_spill_path(out, i).exists() for i in range(len(old["sources"])))
        if spilled:
            manifest = old
            skipped = list(old.get("skipped", [])) + [s for s in skipped if s not in old.get("skipped", [])]
        else:
            logger.warning("%s: spilled windows missing; re-planning from the sources", out)

    # 2. plan: read and validate every source before any estimation
    if manifest is None:
        good = []
        for src, fp in fps:
            try:
                wins, counts = _load_windows(src, length, stride)
            except DataError as e:
                if not skip_bad:
                    raise
                skipped.append({"source": str(src) if not isinstance(src, Windows) else "<windows>",
                                "error": str(e), "sha256": fp["sha256"]})
                continue
            good.append((wins, {**fp, **counts}))
        if not good:
            raise DataError("estimate_dataset: no usable source ("
                            + "; ".join(s["error"] for s in skipped) + ")")
        chunks = []
        for i, (wins, _) in enumerate(good):
            for a in range(0, len(wins), int(chunk_size)):
                chunks.append({"id": f"c{len(chunks):05d}", "source": i, "start": a,
                               "stop": min(a + int(chunk_size), len(wins))})
        srcs = [s for _, s in good]
        plan_id = hashlib.sha256(json.dumps({"p": params, "s": [s["sha256"] for s in srcs]},
                                            sort_keys=True, default=str).encode()).hexdigest()
        manifest = {"version": MANIFEST_VERSION, "plan_id": plan_id,
                    "created": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                    "params": params, "sources": srcs, "skipped": skipped,
                    "skipped_sources": [{"source": s["source"], "sha256": s.get("sha256")} for s in skipped],
                    "chunks": chunks, "done": {}}
        if old is not None and old.get("plan_id") == plan_id and old.get("chunks") == chunks:
            manifest["done"] = dict(old.get("done", {}))  # the same plan: finished chunks stay
        for i, (wins, _) in enumerate(good):
            atomic_write(_spill_path(out, i), wins.save)
        del good
        _write_json(mpath, manifest)
    for s in skipped:
        logger.warning("skipped %s: %s", s["source"], s["error"])

    # 3. estimate the chunks not done yet
    cdir = out / "chunks"
    done = {cid for cid in manifest["done"]
            if (cdir / f"{cid}.parquet").exists() and (cdir / f"{cid}.nc").exists()}
    manifest["done"] = {k: v for k, v in manifest["done"].items() if k in done}
    todo = [c for c in manifest["chunks"] if c["id"] not in done]
    names = [s["path"] or f"<windows {k}>" for k, s in enumerate(manifest["sources"])]
    cache = _SourceCache(out)
    if client is None:
        for c in tqdm(todo, desc="chunks", unit="chunk", disable=not progress):
            w = cache.get(c["source"])[c["start"]:c["stop"]]
            table, nc = _estimate_chunk(w, c["id"], job, seed)
            _finish_chunk(out, manifest, c, table, nc, names[c["source"]])
    elif todo:
        _run_with_client(client, todo, cache, manifest, out, manifest, job, seed,
                         threads_per_worker, progress, names)

    # 4. one table, in plan order
    table = pd.concat([pd.read_parquet(cdir / f"{c['id']}.parquet") for c in manifest["chunks"]],
                      ignore_index=True)
    atomic_write(out / "summary.parquet", lambda tmp: table.to_parquet(tmp, index=False))
    atomic_write(out / "summary.csv", lambda tmp: table.to_csv(tmp, index=False))
    table.attrs.update({"out": str(out), "skipped": skipped, "sources": manifest["sources"],
                        "computed": len(todo), "reused": len(manifest["chunks"]) - len(todo)})
    return table


def local_client(n_workers: int | None = None, threads_per_worker: int = 1, processes: bool = True, **kwargs):
    """A ``dask.distributed.Client`` on a new ``LocalCluster`` of ``n_workers`` processes
    (default: one per core / ``threads_per_worker``), torch set to ``threads_per_worker``
    threads on each so workers do not oversubscribe the cores. Close it with ``.close()`` and
    ``.cluster.close()`` (or use it as a context manager)."""
    from dask.distributed import Client, LocalCluster

    if n_workers is None:
        n_workers = max((os.cpu_count() or 1) // int(threads_per_worker), 1)
    kwargs.setdefault("dashboard_address", ":0")
    kwargs.setdefault("silence_logs", logging.ERROR)
    cluster = LocalCluster(n_workers=int(n_workers), threads_per_worker=int(threads_per_worker),
                           processes=processes, **kwargs)
    client = Client(cluster)
    if processes:
        client.run(_set_torch_threads, int(threads_per_worker))
    return client
