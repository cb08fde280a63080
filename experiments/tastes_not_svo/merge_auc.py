"""Does the DEFAULT reward's α tell yielding lag drivers from non-yielding ones?

The merge pairs of ``svo-infer validate`` (:func:`svo_infer.sim.merges.merge_pairs`, mode
``"svo"``): a MaxEnt lag driver F whose α decides whether it yields to the merger M. The
drivers plan with :func:`~svo_infer.sim.merges.pairs_reward` (the paper's reward, proximity
× 25); the estimator here is NOT given that reward but the default one
(``RewardModel.response()``), in two versions:

* ``before``: the response reward as it was (R_g = follower braking only; the named legacy
  set ``"response-v1"``);
* ``after``: today's ``RewardModel.response()`` (R_g = follower braking + merger gap).

F's α is the pooled posterior mean over its windows before the merge (the ``pre`` set of
:func:`svo_infer.analysis.validity.validate_merges`: windows ending after the interaction
start and at or before M's crossing, exact grid posterior, ``overlap="share"``). The AUC is
that of "a yielding F has the larger α" with a stratified bootstrap 90 % interval (the
resampling of :func:`svo_infer.analysis.statistics.bootstrap_auc`, 5 % and 95 % quantiles).

Usage::

    python experiments/tastes_not_svo/merge_auc.py --pairs 40 --seed 0 \
        --actions longitudinal both --out experiments/tastes_not_svo/results/merge_auc.json
"""

from __future__ import annotations

import argparse
import json
import logging
import pickle
import time
from pathlib import Path

import numpy as np

import svo_infer as svo
from svo_infer.analysis.statistics import auc, bootstrap_auc
from svo_infer.analysis.validity import validate_merges
from svo_infer.model.reward import FEATURE_SETS, MergerGap, RewardModel
from svo_infer.sim.merges import merge_pairs


class PotentialMergerGap(MergerGap):
    """Sensitivity variant, not the default: the approach gate floored at ``G_MIN``, so that an
    adjacent car ahead/beside counts as a potential merger before it moves laterally."""

    G_MIN = 0.25

    def gates(self, vy_k):
        return tuple(self.G_MIN + (1 - self.G_MIN) * g for g in super().gates(vy_k))


def rewards():
    """``before``: the response reward without the merger gap; ``after``: today's default;
    ``floor``: the sensitivity variant :class:`PotentialMergerGap` (custom registry)."""
    v1 = FEATURE_SETS["response-v1"]
    return {"before": RewardModel(features=v1),
            "after": RewardModel.response(),
            "floor": RewardModel(features=(*v1, PotentialMergerGap()))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--actions", nargs="+", default=["longitudinal"])
    ap.add_argument("--which", nargs="+", default=["before", "after"])
    ap.add_argument("--n-boot", type=int, default=2000)
    ap.add_argument("--cache", default="/tmp/merge_auc_sim_{pairs}_{seed}.pkl")
    ap.add_argument("--scoring", nargs="+", default=["first-action"], choices=["first-action", "window"],
                    help="the likelihood's scoring: first-action (the default model: a receding-horizon "
                         "driver's law) and/or window (the law of a driver who executes whole plans, as "
                         "merge_pairs' drivers do: commit = 14)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    cache = Path(a.cache.format(pairs=a.pairs, seed=a.seed))
    key = (a.pairs, a.seed)
    if cache.exists() and pickle.loads(cache.read_bytes())["key"] == key:
        tracks, pairs = (pickle.loads(cache.read_bytes())[k] for k in ("tracks", "pairs"))
    else:
        t0 = time.time()
        tracks, _, pairs = merge_pairs(a.pairs, a.seed, mode="svo")
        cache.write_bytes(pickle.dumps({"key": key, "tracks": tracks, "pairs": pairs}))
        print(f"simulated {a.pairs} pairs in {time.time() - t0:.0f} s; "
              f"{int(pairs['yielded'].sum())} yielded")
    results = []
    for scoring, actions, which in ((s, ac, w) for s in a.scoring for ac in a.actions for w in a.which):
        rm = rewards()[which]
        spec = svo.LikelihoodSpec(reward=rm, actions=actions, scoring=scoring)
        t0 = time.time()
        rep = validate_merges(tracks, likelihood=spec, progress=False, compare=False,
                              n_boot=200, repeats=2, seed=a.seed)
        ev = rep.events[rep.events["left_out_pre"] == ""]
        alpha, y = ev["alpha_pre"].to_numpy(), ev["yielded"].astype(bool).to_numpy()
        lo, hi = bootstrap_auc(alpha, y, a.n_boot, np.random.default_rng(a.seed), level=0.90)
        r = dict(which=which, actions=actions, scoring=scoring, pairs=a.pairs, seed=a.seed,
                 features=list(rm.feature_names),
                 n=int(len(ev)), n_yield=int(y.sum()), n_not=int((~y).sum()),
                 auc=float(auc(alpha, y)), auc_low90=lo, auc_high90=hi,
                 mean_alpha_yield=float(alpha[y].mean()),
                 mean_alpha_not=float(alpha[~y].mean()),
                 left_out=rep.metrics["pre"]["left_out"], seconds=round(time.time() - t0))
        truth = pairs.set_index("lag_id")["alpha"]
        r["auc_true_alpha"] = float(auc(truth.loc[ev["lag_id"]].to_numpy(), y))
        r["corr_true_alpha"] = float(np.corrcoef(alpha, truth.loc[ev["lag_id"]])[0, 1])
        print(json.dumps(r))
        results.append(r)
    if a.out:
        Path(a.out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
