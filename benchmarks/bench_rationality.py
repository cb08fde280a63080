"""Throughput of the posterior with the rationality β on windows built from a recording (the
bundled HighD sample: up to 8 neighbours per window), against the 1-D (β = 1) grid in the same run.

    python benchmarks/bench_rationality.py [--n 1000]
"""

from __future__ import annotations

import argparse
import time
import warnings

import torch

import svo_infer as svo


def _built(spec, wins):
    """The likelihood of ``spec`` on ``wins`` with its parts computed (the precompute)."""
    lik = spec.build(wins)
    lik.parts()
    return lik


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--quick", action="store_true", help="N = 300")
    args = p.parse_args(argv)
    n = 300 if args.quick else args.n
    warnings.simplefilter("ignore")
    torch.set_num_threads(2)
    tracks = svo.resample(svo.read_tracks(svo.sample_data_path("highd/01_tracks.csv")), hz=5)
    wins = svo.windows(tracks, stride=2)
    reps = -(-n // len(wins))
    wins = svo.Windows.concat([wins] * reps)[:n]
    k = int(wins.neighbour_mask.any(-1).sum(-1).float().mean())
    rat = svo.RationalityPrior()
    svo.estimate(wins[:4], progress=False, warn=False)  # warm-up (TorchScript, lazy imports), untimed
    rows = []
    for label, spec in (("paper reward", svo.LikelihoodSpec()), ("response reward", svo.LikelihoodSpec(
            reward=svo.RewardModel.response()))):
        lik, t_pre = _timed(lambda spec=spec: _built(spec, wins))
        _, t_1d = _timed(lambda lik=lik: svo.estimate(wins, likelihood=lik, progress=False, warn=False))
        lik2, _ = _timed(lambda spec=spec: _built(spec.replace(rationality=rat), wins))
        post2, t_2d = _timed(lambda lik2=lik2: svo.estimate(wins, likelihood=lik2, progress=False, warn=False))
        _, t_hmc = _timed(lambda lik2=lik2: svo.estimate(wins, likelihood=lik2, sampler="hmc", progress=False,
                                                         warn=False))
        _, t_sum = _timed(lambda post2=post2: post2.summary())
        rows.append((label, t_pre, t_1d, t_2d, t_hmc, t_sum))
    print(f"N = {n} windows from the HighD sample (mean {k} neighbours present per window), 2 torch threads\n")
    print("| reward | precompute [ms/window] | 1-D grid β=1 [windows/s] | (α, β) grid [windows/s] | ratio to 1-D | "
          "HMC + exact β [windows/s] | summary() [ms/window] |\n|---|---|---|---|---|---|---|")
    for label, t_pre, t_1d, t_2d, t_hmc, t_sum in rows:
        print(f"| {label} | {1000 * t_pre / n:.2f} | {n / t_1d:.0f} | {n / t_2d:.0f} | {t_1d / t_2d:.2f} | "
              f"{n / t_hmc:.0f} | {1000 * t_sum / n:.2f} |")
    print("\nThe (α, β) posterior is exact: α from its β-marginal by quadrature, β | α from its Gamma "
          "conditional. Precompute = reward derivatives and the likelihood's parts (once per window).")


if __name__ == "__main__":
    main()
