"""Reward learning and population-model timings (markdown table on stdout; ``--quick``).

* one ``fit_reward`` epoch (Adam, batch 256, 64 quadrature nodes) over N windows, attention
  off (per-feature sums) and on (per-step contraction + the attention encoder);
* the population model (Pyro NUTS, chains one after another) on M windows.

Windows are synthetic contexts with actions drawn from the model (tests/_windows.py).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _windows import laplace_windows, synthetic_windows  # noqa: E402

from svo_infer.infer.samplers import NUTS  # noqa: E402
from svo_infer.model.distributions import TruncatedNormal  # noqa: E402
from svo_infer.model.priors import default_prior  # noqa: E402
from svo_infer.model.reward import RewardModel, default_weights  # noqa: E402
from svo_infer.workflows.population import fit_population  # noqa: E402
from svo_infer.workflows.reward_learning import fit_reward  # noqa: E402


def site(n, reward, seed, prior):
    base = synthetic_windows(n, seed=seed)
    g = torch.Generator().manual_seed(seed)
    alpha = prior.icdf(torch.rand(n, generator=g, dtype=torch.float64))
    return laplace_windows(base, alpha, reward=reward, seed=seed)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    n_fit = 250 if args.quick else 1000
    n_pop = 50 if args.quick else 200
    warm, samp, chains = (100, 100, 2) if args.quick else (300, 300, 4)
    torch.manual_seed(0)
    rows = []
    w = site(n_fit + 100, RewardModel(), 0, default_prior())
    tr, va = w[np.arange(n_fit)], w[np.arange(n_fit, n_fit + 100)]
    for att in (False, True):
        t0 = time.perf_counter()
        res = fit_reward(tr, va, epochs=1, attention=att, batch_size=256, progress=False)
        dt = time.perf_counter() - t0
        rows.append((f"fit_reward, 1 epoch, attention {'on' if att else 'off'}", f"{n_fit} windows (+100 val)",
                     f"{dt:.2f} s", f"val loglik {res.val_loglik_default:.3f} → {res.val_loglik_fitted:.3f} /window"))
    reward = RewardModel(weights={k: 10 * v for k, v in default_weights().items()})
    wp = site(n_pop, reward, 1, TruncatedNormal(0.5, 0.35, -math.pi / 2, math.pi))
    t0 = time.perf_counter()
    fit = fit_population(wp, reward=reward, sampler=NUTS(num_warmup=warm, num_samples=samp, num_chains=chains), seed=0)
    dt = time.perf_counter() - t0
    s = fit.summary
    post = fit.idata.posterior
    ci = {k: np.quantile(post[k].values.ravel(), [0.05, 0.95]) for k in ("mu_pop", "sigma_pop")}
    a_rhat = s.loc[[i for i in s.index if i.startswith("alpha")], "r_hat"]
    rows.append((f"fit_population, NUTS {chains}×({warm}+{samp}), chains in sequence", f"{n_pop} windows",
                 f"{dt:.1f} s",
                 f"μ {s.loc['mu_pop', 'mean']:.3f} [90 %: {ci['mu_pop'][0]:.3f}, {ci['mu_pop'][1]:.3f}] (truth 0.5, "
                 f"R-hat {s.loc['mu_pop', 'r_hat']:.3f}), σ {s.loc['sigma_pop', 'mean']:.3f} "
                 f"[{ci['sigma_pop'][0]:.3f}, {ci['sigma_pop'][1]:.3f}] (truth 0.35, R-hat "
                 f"{s.loc['sigma_pop', 'r_hat']:.3f}); α_n R-hat > 1.01 on {(a_rhat > 1.01).mean():.1%}, max "
                 f"{a_rhat.max():.3f}; divergences {int(fit.idata.sample_stats['diverging'].sum())}"))
    print(f"torch threads: {torch.get_num_threads()}\n")
    print("| task | size | time | note |\n|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
