"""Generate (or resume) the two-interaction prediction data set of "does SVO help prediction?"
(`experiments/svo_helps_prediction/`).

Simulates ``--scenes`` scenes in chunks (:func:`svo_infer.sim.interactions.interaction_dataset`),
estimates each target's SVO posterior from its whole track up to each clip's origin, and caches
one ``.npz`` pair per chunk under ``--cache`` (default ``.cache/svo_infer``, git-ignored); a run
that is interrupted resumes at the first missing chunk. ``--workers N`` runs the chunks on a
local Dask cluster of N single-threaded processes (:func:`svo_infer.workflows.batch.local_client`).

    python scripts/make_interaction_data.py --scenes 3800 --workers 2
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=3800)
    p.add_argument("--chunk-size", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cache", default=None, help="cache folder (default .cache/svo_infer)")
    p.add_argument("--workers", type=int, default=0, help="Dask workers (0: run here)")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from svo_infer.sim.interactions import interaction_dataset

    client = None
    if a.workers:
        from svo_infer.workflows.batch import local_client

        client = local_client(a.workers, threads_per_worker=1)
    t0 = time.perf_counter()
    try:
        data = interaction_dataset(
            a.scenes,
            a.seed,
            chunk_size=a.chunk_size,
            cache_dir=a.cache,
            client=client,
            progress=not a.quiet,
        )
    finally:
        if client is not None:
            client.close()
            client.cluster.close()
    i = data.info
    print(
        f"{len(data)} clips from {i['n_scenes']} scenes ({i['n_chunks']} chunks, "
        f"{i['cached_chunks']} from cache) in {time.perf_counter() - t0:.1f} s; "
        f"simulation {i['sim_s']:.1f} s, posteriors {i['posterior_s']:.1f} s (summed over chunks)"
    )
    r = np.corrcoef(data.alpha, data.post_mean)[0, 1]
    rw = np.corrcoef(data.alpha, data.window_mean)[0, 1]
    print(
        f"corr(true α, posterior mean): whole track {r:.3f}, last window only {rw:.3f}; "
        f"mean posterior sd {data.post_sd.mean():.3f} rad (last window {data.window_sd.mean():.3f})"
    )


if __name__ == "__main__":
    main()
