r"""Learning the reward's feature weights θ (and optionally γ and the temporal attention) by
marginal likelihood.

Objective (maximised; we minimise its negative mean per window)::

    Σ_n log ∫ P(u_n | α, θ) p(α) dα
        ≈ Σ_n logsumexp_j [ log P(u_n | α_j, θ) + log p(α_j) + log w_j ]

``P(u | α, θ)`` is the demo-mode Laplace likelihood (:func:`svo_infer.model.likelihood.laplace_log_likelihood`);
the α integral is Gauss–Legendre quadrature with ``grid_size`` nodes ``α_j`` and weights ``w_j`` on
the prior's support (fixed during the fit). A window's ``−H(α)`` that is not positive definite
with margin at a node is evaluated with the library's smooth eigenvalue floor (as everywhere
else); the share of such (node, window) pairs is reported in the history.

Why it is cheap: ``R_α`` is linear in θ (and in each step's weight ``γ^t w_t``), so the
per-feature gradients and Hessians w.r.t. ``u`` are computed **once** per window at the
demonstration; an optimiser step is a weighted sum plus a batched Cholesky:

* attention off and γ fixed — per-feature sums ``(N, F, d)``, ``(N, F, d, d)`` from
  :meth:`RewardModel.derivatives` and ``groups(θ)``;
* attention on, or γ learned — per-step, per-feature derivatives in the 8-dimensional local
  variable ``y_t = c_t + M_t u`` (``(N, T, F, 8)``, ``(N, T, F, 8, 8)``), contracted with
  ``s_t = γ^t w_t`` and the constant ``M_t`` inside the loop. (``RewardModel.derivatives``
  detaches ``step_weights``, so it cannot be used for the gradient w.r.t. ``w``; the per-step
  contraction is the same algebra and is checked against it in the tests.)

Parametrisation and identifiability
-----------------------------------
Weights are positive: ``θ_f = exp(η_f)``. The **effort weight is held fixed by default**
(``learn`` leaves it out): effort ``−(ax² + ay²)/A0²`` is α-independent and, per window,
collinear with ``cos α · (accel + lateral)`` (all three are quadratic in the acceleration).
The two are told apart only through how ``cos α`` varies across windows — i.e. through the
fixed prior on α — so the likelihood surface along that direction is nearly flat (an overall
rescaling of the effort-vs-comfort balance trades against the α distribution). Fixing effort
pins the scale that the MaxEnt likelihood otherwise confounds with the prior, and keeps
α's meaning (the balance of ``R_i`` and ``R_g``) comparable with the default weights.
Pass ``learn=(..., "effort")`` to learn it anyway.

γ (only with ``learn_gamma=True``) is ``sigmoid(η_γ)`` in (0, 1).
"""

from __future__ import annotations

import copy
import logging
import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch

from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.likelihood import LikelihoodSpec, as_spec, laplace_at_nodes, select_actions
from svo_infer.model.priors import as_prior
from svo_infer.model.reward import RewardModel, group_matrix

__all__ = ["fit_reward", "FitResult", "marginal_log_likelihood", "learning_spec", "LEARNABLE", "IDENTIFIABLE",
           "REGULARISED_WARN",
           "SMOOTHING_STEPS", "SMOOTHED_FEATURES"]

logger = logging.getLogger(__name__)

LEARNABLE = ("speed", "accel", "jerk", "lateral", "proximity", "headway", "lane_change",
             "clearance", "gap_ahead", "follower_braking")
#: the weights learned by default: those recovered on simulated drivers (docs/model.md, "Reward
#: learning"); accel is collinear with effort (−75 % on 1,000 windows), headway and lane_change
#: poorly determined (+109 % / −59 % across seeds)
IDENTIFIABLE = ("speed", "jerk", "lateral", "proximity")  # those of them in the reward's feature set
SMOOTHING_STEPS = 3  # fit_reward: smoothing wider than this many window steps hides jerk and accel
SMOOTHED_FEATURES = ("jerk", "accel")  # differences of the actions on the smoothing's time scale
REGULARISED_WARN = 0.05  # warn when more than this share of (node, window) pairs needs the eigenvalue floor


@dataclass
class FitResult:
    """Result of :func:`fit_reward`.

    reward : the fitted :class:`RewardModel` (best validation epoch); ``reward.save(path)``.
    history : DataFrame ``epoch, train_nll, val_nll`` (mean negative marginal log-likelihood
        per window [nats]; epoch 0 is the starting point) plus ``regularised`` (share of
        (node, window) pairs on the eigenvalue floor) and ``gamma``.
    val_loglik_default, val_loglik_fitted : mean held-out marginal log-likelihood per window
        [nats] with the starting reward (default weights unless ``reward`` was given) and with
        the fitted one (and fitted attention, when used).
    attention_state : JSON-serialisable state of the fitted attention (None without it);
        ``attention`` is the module itself.
    n_val : number of validation windows (multiply the per-window figures by it for totals).
    likelihood : the fitted :class:`~svo_infer.model.likelihood.LikelihoodSpec` (fitted reward, the
        same expansion and scored actions, the fitted attention), for ``estimate``/``track``.
    intervals : DataFrame of the learned weights with 90 % intervals from the Laplace
        approximation of the training objective in log θ (``feature, weight, sd_log, low_90,
        high_90``); the attention and γ held at their fitted values.
    """

    reward: RewardModel
    history: pd.DataFrame
    val_loglik_default: float
    val_loglik_fitted: float
    attention_state: dict | None = None
    attention: object = None
    best_epoch: int = 0
    n_val: int = 0
    extra: dict = field(default_factory=dict)
    likelihood: LikelihoodSpec | None = None  # the fitted spec: use it as estimate(..., likelihood=)
    intervals: pd.DataFrame | None = None  # feature, weight, sd_log, low_90, high_90

    def step_weights(self, windows):
        """Per-step weights (N, T) of the fitted attention (None without attention)."""
        if self.attention is None:
            return None
        with torch.no_grad():
            return self.attention.step_weights(windows)


# ---------------------------------------------------------------------------- derivatives
class _Derivs:
    """Derivatives at the demonstration, once per window.

    ``mode="sum"``: per-feature sums with the reward's own γ (attention off, γ fixed).
    ``mode="step"``: per-step local derivatives (contracted with s_t = γ^t w_t per step).
    """

    def __init__(self, windows, reward: RewardModel, mode: str):
        self.mode = mode
        self.features = reward.features
        self.n = len(windows)
        if mode == "sum":
            D = reward.derivatives(windows)
            self.grad, self.hess = D.grad, D.hess  # (N, F, d), (N, F, d, d)
        else:
            c, M = reward.local_map(windows)
            u = windows.flat_actions().detach()
            y = c + torch.einsum("tyd,nd->nty", M, u)
            _, self.gy, self.hy = reward.local_derivatives(y, windows)  # (N,T,F,8), (N,T,F,8,8)
            self.M = M  # (T, 8, d)

    @property
    def T(self):
        return self.M.shape[0] if self.mode == "step" else None

    def groups(self, theta: torch.Tensor, idx=None, s: torch.Tensor | None = None):
        """(None, grad (n, 3, d), hess (n, 3, d, d)) for weights θ (F,) and step factors s (n, T)."""
        G = group_matrix(theta, self.features)
        if self.mode == "sum":
            grad = self.grad if idx is None else self.grad[idx]
            hess = self.hess if idx is None else self.hess[idx]
            return None, torch.einsum("gf,nfd->ngd", G, grad), torch.einsum("gf,nfde->ngde", G, hess)
        gy = self.gy if idx is None else self.gy[idx]
        hy = self.hy if idx is None else self.hy[idx]
        gyg = torch.einsum("gf,ntfa->ntga", G, gy) * s[:, :, None, None]
        grad = torch.einsum("tad,ntga->ngd", self.M, gyg)
        hyg = torch.einsum("gf,ntfab->ntgab", G, hy) * s[:, :, None, None, None]
        HM = torch.einsum("ntgab,tbe->ntgae", hyg, self.M)
        hess = torch.einsum("tad,ntgae->ngde", self.M, HM)
        return None, grad, 0.5 * (hess + hess.transpose(-1, -2))


def _grid_size(grid_size, legacy: dict) -> int:
    """``grid_size``, or the deprecated keyword ``grid`` of earlier releases."""
    unknown = set(legacy) - {"grid"}
    if unknown:
        raise TypeError(f"unexpected keyword argument(s) {sorted(unknown)}")
    if "grid" in legacy:
        import warnings

        warnings.warn("grid= is deprecated; use grid_size=", DeprecationWarning, stacklevel=3)
        return int(legacy["grid"])
    return int(grid_size)


def _quadrature(prior: TruncatedNormal, grid: int):
    """Gauss–Legendre nodes (G,) on a scalar prior's support and log(prior × weight) (G,)."""
    low, high = float(prior.low), float(prior.high)
    x, w = np.polynomial.legendre.leggauss(int(grid))
    nodes = torch.as_tensor(0.5 * (high + low) + 0.5 * (high - low) * x, dtype=torch.float64)
    logw = torch.as_tensor(np.log(0.5 * (high - low) * w), dtype=torch.float64)
    return nodes, logw + prior.log_prob(nodes)


def _marginal(groups, nodes, logw, actions="both"):
    """log ∫ P(u_n|α) p(α) dα (n,) by quadrature, and the share of floored (node, window) pairs."""
    ll, ok = laplace_at_nodes(select_actions(groups, actions), nodes)
    return torch.logsumexp(ll + logw[:, None], 0), 1.0 - ok.double().mean()


def _weight_intervals(eta, names, n, batch_loss, D, feats, batch_size) -> pd.DataFrame:
    """90 % intervals of the learned weights: the inverse Hessian of the total training NLL in
    log θ (a Laplace approximation; flat directions give wide intervals)."""
    if len(names) == 0:
        return pd.DataFrame(columns=["feature", "weight", "sd_log", "low_90", "high_90"])
    e0 = eta.detach().clone()

    def total(e):
        with torch.no_grad():
            eta.copy_(e)
        out = 0.0
        for a in range(0, n, max(int(batch_size), 64)):
            idx = torch.arange(a, min(a + max(int(batch_size), 64), n))
            loss, _ = batch_loss(D, feats, idx)
            out = out + loss * len(idx)
        return out

    k = len(e0)
    H = torch.zeros(k, k, dtype=torch.float64)
    for i in range(k):  # Hessian by differences of analytic gradients (the objective is smooth in log θ)
        h = 1e-4
        grads = []
        for sgn in (1.0, -1.0):
            e = e0.clone()
            e[i] += sgn * h
            eta.grad = None
            total(e).backward()
            grads.append(eta.grad.detach().clone())
        H[i] = (grads[0] - grads[1]) / (2 * h)
    with torch.no_grad():
        eta.copy_(e0)
    eta.grad = None
    H = 0.5 * (H + H.T)
    lam, V = torch.linalg.eigh(H)
    cov = (V / lam.clamp(min=1e-9)) @ V.T
    sd = cov.diagonal().clamp(min=0).sqrt()
    w = torch.exp(e0)
    return pd.DataFrame({"feature": names, "weight": w.numpy(), "sd_log": sd.numpy(),
                         "low_90": torch.exp(e0 - 1.645 * sd).numpy(), "high_90": torch.exp(e0 + 1.645 * sd).numpy()})


def learning_spec(spec: LikelihoodSpec) -> LikelihoodSpec:
    """The likelihood reward learning uses for ``spec``: the same reward, scored actions and
    attention, with the demonstration expansion, window scoring, β = 1 and the tastes assumed —
    the one whose gradient in θ is cheap (the optimum would need gradients through u*(α);
    first-action scoring and censoring leave most actions out; β is the overall scale of θ, and
    the population's speed weight and desired speed are what is learned, which the weights
    themselves then carry)."""
    return spec.replace(laplace="demo", rationality=None, scoring="window", censor=None, nuisance=None)


def _demo_spec(likelihood, reward, where, spec: LikelihoodSpec | None = None) -> LikelihoodSpec:
    """The learning likelihood of the entry point's ``likelihood=``/``reward=`` (None: the
    default model's; ``spec``: their :func:`as_spec`, when the caller has it); an explicit spec
    that differs from its learning likelihood is warned about."""
    spec = spec or as_spec(likelihood, reward, where)
    learn = learning_spec(spec)
    if likelihood is not None and learn != spec:
        warnings.warn(f"{where}: the reward is learned and scored with learning_spec(likelihood) — laplace='demo', "
                      f"scoring='window', β = 1, no censoring, tastes assumed — not with laplace={spec.laplace!r}, "
                      f"scoring={spec.scoring!r}, rationality={'on' if spec.rationality else 'off'}", stacklevel=3)
    return learn


def marginal_log_likelihood(windows, *, prior: TruncatedNormal | None = None, reward: RewardModel | None = None,
                            likelihood: LikelihoodSpec | None = None, grid_size: int = 64, step_weights=None,
                            chunk: int = 256, **legacy) -> torch.Tensor:
    """Per-window marginal log-likelihood ``log ∫ P(u_n | α) p(α) dα`` (N,) [nats].

    Parameters
    ----------
    windows : Windows (N).
    prior : scalar TruncatedNormal (default :func:`~svo_infer.model.priors.default_prior`).
    reward, likelihood : the likelihood (``LikelihoodSpec``, default the default model), scored
        with :func:`learning_spec` of it (demo expansion, window scoring, β = 1; ``actions`` and
        ``attention`` are honoured; an explicit spec that differs is warned about).
    grid_size : Gauss–Legendre nodes on the prior's support (``grid`` is its deprecated name).
    step_weights : (N, T) per-step weights overriding the spec's attention.
    chunk : windows per block (memory bound).
    """
    spec = _demo_spec(likelihood, reward, "marginal_log_likelihood")
    prior = as_prior(prior, scalar=True, where="marginal_log_likelihood")
    nodes, logw = _quadrature(prior, _grid_size(grid_size, legacy))
    theta = spec.reward.weight_vector()
    out = []
    with torch.no_grad():
        sw_all = step_weights if step_weights is not None else spec.step_weights(windows)
        for a in range(0, len(windows), chunk):
            w = windows[np.arange(a, min(a + chunk, len(windows)))]
            sw = None if sw_all is None else sw_all[a:a + chunk]
            g = spec.reward.derivatives(w, step_weights=sw).groups(theta)
            out.append(_marginal(g, nodes, logw, spec.actions)[0])
    return torch.cat(out)


# ---------------------------------------------------------------------------- fit
def fit_reward(windows_train, windows_val, *, prior: TruncatedNormal | None = None,
               reward: RewardModel | None = None, likelihood: LikelihoodSpec | None = None, learn=None, learn_gamma: bool = False, attention=None, epochs: int = 100,
               lr: float = 0.05, lr_attention: float = 3e-3, batch_size: int = 256, patience: int = 10,
               grid_size: int = 64, seed: int = 0, progress: bool = True, min_delta: float = 1e-5,
               optimizer: str = "adam", lbfgs_iter: int = 10, weight_bounds=(0.01, 100.0),
               smoothing_s: float | None = None, **legacy) -> FitResult:
    """Learn the reward's feature weights by maximising the marginal likelihood.

    Parameters
    ----------
    windows_train, windows_val : Windows (e.g. the first two parts of :func:`svo_infer.split`).
    prior : TruncatedNormal prior on α (scalar); default :func:`svo_infer.default_prior`.
    reward : RewardModel, starting weights, feature set and γ (default
        :meth:`RewardModel.response`, γ = 0.95); shorthand for ``likelihood=LikelihoodSpec(reward=reward)``.
    likelihood : LikelihoodSpec, the likelihood whose reward is learned (default: the default
        model). Learning uses :func:`learning_spec` of it — the demonstration expansion, window
        scoring, β = 1 (a warning says so when an explicit spec differs); its ``actions`` are
        honoured, e.g. ``"longitudinal"``, and its attention, if any, is the starting attention.
        ``FitResult.likelihood`` is ``likelihood`` with the fitted reward.
    learn : feature names whose weights are learned (default: those of :data:`IDENTIFIABLE` —
        speed, jerk, lateral, proximity, the ones recovered on simulated drivers — that the
        reward's feature set has; any of its features may be named).
    weight_bounds : (low, high) factors bounding each learned weight relative to its starting
        value (default ×0.01 … ×100; None: unbounded); weights that end at a bound are listed in
        ``extra["at_bound"]``. (A real on-ramp recording drove jerk from 0.25 to 401 fitting the
        position smoothing — the bound makes that visible instead of silent.)
    smoothing_s : the width [s] of the filter the positions were smoothed with before
        differencing (NGSIM: 2.1 s, INTERACTION/CommonRoad: 1.0 s; the loaders record it as
        ``tracks.attrs["smooth_s"]``, which the CLI passes). Features that are differences of
        the actions on time scales below it — ``jerk`` (a third difference over 3 steps) and
        ``accel`` — then describe the filter, not the driver (on a real on-ramp recording the
        jerk weight went ×1,600 fitting the smoothing), so they are not learned when
        ``smoothing_s`` exceeds :data:`SMOOTHING_STEPS` window steps: they keep their starting
        weights, with a warning, and are listed in ``extra["not_learned_smoothing"]``. None
        (default): the data are taken as unsmoothed.
    learn_gamma : also learn the discount γ ∈ (0, 1).
    attention : None/False (w_t = 1), True (a fresh :class:`~svo_infer.model.attention.TemporalAttention`
        with context inputs) or a TemporalAttention module, trained jointly (``lr_attention``
        with Adam; with L-BFGS all parameters share its line search — Adam is what learned
        context weights in the tests).
    epochs, lr, batch_size, patience : Adam on log θ (and logit γ) with learning rate ``lr``,
        mini-batches of ``batch_size`` windows; stop when the validation NLL has not improved
        by ``min_delta`` for ``patience`` epochs; the best-validation state is returned.
    optimizer : ``"adam"`` (default) or ``"lbfgs"``: full-batch L-BFGS (strong-Wolfe line
        search), one epoch = ``lbfgs_iter`` iterations over the whole training split (the
        batches of ``batch_size`` only bound memory); converges in a few epochs on small
        problems. ``lr`` is ignored by L-BFGS (step 1, line search).
    grid_size : Gauss–Legendre nodes for the α integral (``grid`` is its deprecated name).
    seed : seeds the batch order and the attention's initialisation.
    progress : log one line per epoch (logger ``svo_infer.workflows.reward_learning``, level INFO) and show a tqdm bar.
    """
    from tqdm.auto import tqdm

    from svo_infer.model.attention import TemporalAttention

    user_spec = as_spec(likelihood, reward, "fit_reward")
    spec = _demo_spec(likelihood, reward, "fit_reward", user_spec)
    if spec.attention is not None:
        if attention not in (None, False):
            raise ValueError("fit_reward: give the attention either as attention= or inside likelihood=, not both")
        attention = spec.attention
    features = spec.reward.feature_names
    if learn is None:
        learn = tuple(n for n in IDENTIFIABLE if n in features)
    unknown = set(learn) - set(features)
    if unknown:
        raise ValueError(f"fit_reward: unknown features {sorted(unknown)}; the reward's ({spec.reward.feature_set} "
                         f"set): {features}")
    smoothed_out = []
    if smoothing_s is not None:
        sm = float(smoothing_s)
        if not (math.isfinite(sm) and sm >= 0):
            raise ValueError(f"fit_reward: smoothing_s must be a width ≥ 0 [s], found {smoothing_s!r}")
        dt = float(windows_train.dt)
        if sm > SMOOTHING_STEPS * dt:
            smoothed_out = [n for n in SMOOTHED_FEATURES if n in learn]
            if smoothed_out:
                warnings.warn(f"fit_reward: not learning {smoothed_out}: the positions were smoothed over "
                              f"{sm:g} s (> {SMOOTHING_STEPS} steps of {dt:g} s), so these features describe "
                              f"the filter, not the driver; they keep their starting weights "
                              f"(smoothing_s=None learns them anyway)", stacklevel=2)
                learn = tuple(n for n in learn if n not in smoothed_out)
    if len(windows_train) == 0 or len(windows_val) == 0:
        raise ValueError("fit_reward: need at least one training and one validation window")
    torch.manual_seed(int(seed))
    rng = np.random.default_rng(int(seed))
    reward0 = spec.reward
    prior = as_prior(prior, scalar=True, where="fit_reward")
    grid_size = _grid_size(grid_size, legacy)
    nodes, logw = _quadrature(prior, grid_size)

    if attention is True:
        attention = TemporalAttention()
    elif attention is False:
        attention = None
    if attention is not None:
        attention = attention.double()
    mode = "step" if (attention is not None or learn_gamma) else "sum"
    dtr = _Derivs(windows_train, reward0, mode)
    dva = _Derivs(windows_val, reward0, mode)
    feats_tr = attention.features(windows_train) if attention is not None else None
    feats_va = attention.features(windows_val) if attention is not None else None
    T = windows_train.horizon - 1

    theta0 = reward0.weight_vector()
    learn_mask = torch.tensor([n in learn for n in features])
    eta = torch.log(theta0[learn_mask]).clone().requires_grad_(True)
    g0 = min(max(float(reward0.gamma), 1e-3), 1 - 1e-3)
    eta_g = torch.tensor(math.log(g0 / (1 - g0)), dtype=torch.float64, requires_grad=learn_gamma)

    if weight_bounds is not None:
        lo_f, hi_f = (float(v) for v in weight_bounds)
        if not 0 < lo_f < 1 < hi_f:
            raise ValueError(f"fit_reward: weight_bounds must be (low < 1 < high) factors, found {weight_bounds!r}")
        eta_lo = eta.detach() + math.log(lo_f)
        eta_hi = eta.detach() + math.log(hi_f)

    def clamp_eta():
        if weight_bounds is not None:
            with torch.no_grad():
                eta.copy_(torch.minimum(torch.maximum(eta, eta_lo), eta_hi))

    def theta_of():
        th = theta0.clone()
        th = th.masked_scatter(learn_mask, torch.exp(eta)) if learn_mask.any() else th
        return th

    def gamma_of():
        return torch.sigmoid(eta_g) if learn_gamma else torch.tensor(float(reward0.gamma), dtype=torch.float64)

    def s_of(feats, idx):
        if mode == "sum":
            return None
        disc = gamma_of() ** torch.arange(T, dtype=torch.float64)
        if attention is None:
            return disc.expand(len(idx), T)
        return disc * attention(feats[idx])

    def batch_loss(D, feats, idx):
        groups = D.groups(theta_of(), idx, s_of(feats, idx))
        m, reg = _marginal(groups, nodes, logw, spec.actions)
        return -m.mean(), reg

    def evaluate(D, feats, n):
        tot, reg, chunk = 0.0, 0.0, max(int(batch_size), 64)
        with torch.no_grad():
            for a in range(0, n, chunk):
                idx = torch.arange(a, min(a + chunk, n))
                loss, r = batch_loss(D, feats, idx)
                tot += float(loss) * len(idx)
                reg += float(r) * len(idx)
        return tot / n, reg / n

    params = [{"params": [eta], "lr": lr}]
    if learn_gamma:
        params.append({"params": [eta_g], "lr": lr})
    if attention is not None:
        params.append({"params": list(attention.parameters()), "lr": lr_attention})
    if optimizer not in ("adam", "lbfgs"):
        raise ValueError(f"fit_reward: optimizer must be 'adam' or 'lbfgs', found {optimizer!r}")
    if optimizer == "adam":
        opt = torch.optim.Adam(params)
    else:
        flat = [p for grp in params for p in grp["params"]]
        opt = torch.optim.LBFGS(flat, lr=1.0, max_iter=int(lbfgs_iter), history_size=20,
                                line_search_fn="strong_wolfe")

    def snapshot():
        return (eta.detach().clone(), eta_g.detach().clone(),
                copy.deepcopy(attention.state_dict()) if attention is not None else None)

    n_tr, n_va = len(windows_train), len(windows_val)
    tr0, _ = evaluate(dtr, feats_tr, n_tr)
    va0, reg0 = evaluate(dva, feats_va, n_va)
    rows = [{"epoch": 0, "train_nll": tr0, "val_nll": va0, "regularised": reg0, "gamma": float(gamma_of())}]
    best, best_state, best_epoch, bad = va0, snapshot(), 0, 0
    logger.info("fit_reward: %d train / %d val windows, mode=%s, epoch 0 val NLL %.4f", n_tr, n_va, mode, va0)
    bar = tqdm(total=int(epochs), desc="fit_reward epochs", disable=not progress, leave=False)
    bs = max(1, int(batch_size))
    for ep in range(1, int(epochs) + 1):
        perm = torch.as_tensor(rng.permutation(n_tr))
        tot = 0.0
        if optimizer == "lbfgs":
            def closure(perm=perm):
                opt.zero_grad()
                total = 0.0
                for a in range(0, n_tr, bs):
                    idx = perm[a:a + bs]
                    loss, _ = batch_loss(dtr, feats_tr, idx)
                    (loss * (len(idx) / n_tr)).backward()
                    total += float(loss.detach()) * len(idx) / n_tr
                return torch.tensor(total, dtype=torch.float64)

            opt.step(closure)
            clamp_eta()
            tot = evaluate(dtr, feats_tr, n_tr)[0] * n_tr
        for a in range(0, n_tr, bs) if optimizer == "adam" else ():
            idx = perm[a:a + bs]
            opt.zero_grad()
            loss, _ = batch_loss(dtr, feats_tr, idx)
            loss.backward()
            opt.step()
            clamp_eta()
            tot += float(loss.detach()) * len(idx)
        va, reg = evaluate(dva, feats_va, n_va)
        rows.append({"epoch": ep, "train_nll": tot / n_tr, "val_nll": va, "regularised": reg,
                     "gamma": float(gamma_of())})
        logger.info("  epoch %3d  train NLL %.4f  val NLL %.4f", ep, tot / n_tr, va)
        bar.update(1)
        bar.set_postfix(val_nll=f"{va:.4f}")
        if va < best - min_delta:
            best, best_state, best_epoch, bad = va, snapshot(), ep, 0
        else:
            bad += 1
            if bad >= int(patience):
                break
    bar.close()

    with torch.no_grad():
        eta.copy_(best_state[0])
        eta_g.copy_(best_state[1])
    if attention is not None:
        attention.load_state_dict(best_state[2])
        attention.eval()
    th = theta_of().detach()
    fitted = RewardModel(weights={n: float(v) for n, v in zip(features, th, strict=True)}, gamma=float(gamma_of()),
                         features=spec.reward.features)
    names = [n for n in features if n in learn]
    at_bound = []
    if weight_bounds is not None:
        at_bound = [n for n, e, lo_, hi_ in zip(names, eta.detach(), eta_lo, eta_hi, strict=True)
                    if e <= lo_ + 1e-9 or e >= hi_ - 1e-9]
        if at_bound:
            warnings.warn(f"fit_reward: weights at their bound (×{lo_f:g} … ×{hi_f:g} of the start): {at_bound}",
                          stacklevel=2)
    reg_share = float(rows[best_epoch]["regularised"])
    if reg_share > REGULARISED_WARN:
        warnings.warn(f"fit_reward: {100 * reg_share:.0f} % of (node, window) evaluations needed the eigenvalue floor "
                      f"(−H(α) not positive definite) at the fitted weights: the likelihood there is a regularised "
                      f"stand-in, not the MaxEnt law", stacklevel=2)
    intervals = _weight_intervals(eta, names, n_tr, batch_loss, dtr, feats_tr, batch_size)
    return FitResult(
        reward=fitted, history=pd.DataFrame(rows), val_loglik_default=-va0, val_loglik_fitted=-best,
        attention_state=attention.state_json() if attention is not None else None, attention=attention,
        best_epoch=best_epoch, n_val=n_va,
        extra={"mode": mode, "train_loglik_default": -tr0, "learn": tuple(learn), "grid_size": int(grid_size),
               "at_bound": at_bound, "regularised": reg_share, "not_learned_smoothing": smoothed_out},
        intervals=intervals,
        likelihood=user_spec.replace(reward=fitted, attention=attention),
    )
