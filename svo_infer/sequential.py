r"""Sequential SVO updates along tracks: each window's posterior is the next window's prior.

Windows of H frames slide along each vehicle's track (default stride one frame); step k is a
vehicle's k-th window (in time order). Three update rules (DESIGN.md, "Sequential updates"):

``exact``
    ``p_k(α) ∝ p_0(α) · Π_{j≤k} L_j(α)`` — the product of all window likelihoods so far.
``moment``
    The paper's Algorithm 1, step 3: the posterior of step k is summarised by its mean and
    variance, a truncated normal on the prior support with those moments
    (:func:`~svo_infer.distributions.fit_truncated_normal`) is the prior of step k + 1.
``forget``
    Like the others, but old evidence is discounted by λ = ``forget`` ∈ (0, 1] so that SVO that
    changes within an episode can be followed. Two modes:

    * ``forget_mode="temper"`` (default): exponential forgetting of the likelihood product,
      ``p_k(α) ∝ p_0(α) · Π_{j≤k} L_j(α)^{λ^{k−j}}``, i.e. ``p_k ∝ p_0 · (p_{k−1}/p_0)^λ · L_k``
      (the previous posterior raised to the power λ, with the initial prior kept at full
      weight — "stabilised forgetting", so the carried belief never becomes flatter than
      the prior). The effective memory is ``1/(1 − λ)`` windows (10 at λ = 0.9).
    * ``forget_mode="inflate"``: moment matching with the carried variance multiplied by 1/λ
      (clamped below the largest variance a truncated normal of that mean can have,
      counted in the ``prior_clamped`` column).

    ``forget=1`` gives ``exact`` (temper) or ``moment`` (inflate).

Why ``forget``/``temper`` is the default: the true SVO of a merging driver changes within an
episode (the paper's case study); ``exact`` and ``moment`` weight the first window as much as
the last, so after a switch their mean stays near the old α for about as many windows as
preceded the switch (tests/test_sequential.py measures it). Tempering is also *exact* — no
moment approximation accumulates — and is cheap:

Implementation. Every window's ``log L_j(α)`` is a Chebyshev series on the prior support
(:class:`~svo_infer.likelihood.ChebyshevLogLik`), so products of likelihoods are sums of
coefficient tables: the composite log-likelihood of step k is ``C_k = λ C_{k−1} + c_k``
(λ = 1 for ``exact``). Because the ``exact`` and ``temper`` targets do not depend on the
previous step's draws, the steps of all vehicles are sampled in one batched
:func:`~svo_infer.inference.estimate` call (one window of the plate per vehicle and step;
each with its own adaptation). ``moment`` and ``inflate`` are recursive: one ``estimate``
call per step, batched over the vehicles at that step, each chain started at the previous
posterior mean with the previous adapted step size and a shorter warm-up
(``num_warmup_next``). The :class:`~svo_infer.likelihood.LaplaceLikelihood` of all windows
is built once.

Overlapping windows (``overlap``). With stride 1, consecutive windows share 13 of their 14
actions. The paper's Algorithm 1 multiplies their likelihoods as if they were independent
evidence (``overlap="count"``), which counts every action up to 14 times: the sequential
posterior is then far narrower than the data warrant (on the simulated merge, 90 % bands held
the truth in 10–38 % of settled windows). The default ``overlap="share"`` raises each window's
likelihood to the power ``w_j = (new actions of window j) / (actions per window)`` — the
first window of a track 1, later ones ``min(stride, H − 1)/(H − 1)`` (1/14 at stride 1) — so
that every action is counted once: a composite likelihood with the magnitude adjustment of
Varin, Reid & Firth (2011). With ``stride ≥ H − 1`` both rules coincide. ``exact`` is then
the product of the weighted likelihoods, and ``forget``'s memory of ``1/(1 − λ)`` windows is
``1/(1 − λ)`` new actions (2 s at λ = 0.9 and 5 Hz).
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from .distributions import TruncatedNormal, fit_truncated_normal, max_truncated_normal_variance
from .inference import METHODS, estimate, grid_posterior
from .likelihood import ChebyshevLogLik, LaplaceLikelihood
from .posterior import ESS_MIN, RHAT_MAX, DiagnosticsWarning

__all__ = ["track", "track_windows", "CompositeLikelihood", "composite_loglik", "UPDATES",
           "FORGET_MODES", "OVERLAPS", "default_track_prior", "overlap_weights"]

UPDATES = ("exact", "moment", "forget")
OVERLAPS = ("share", "count")
FORGET_MODES = ("temper", "inflate")
_MAX_VAR_FRACTION = 0.99  # carried variance cap, fraction of the TN maximum for that mean (fits are
# well conditioned up to ~0.995; beyond, the near-exponential limit loses digits)
_EDGE = 1e-3  # [rad] carried means are kept this far inside the support


def default_track_prior() -> TruncatedNormal:
    """TN(μ=0, σ=π/4) on [−π/2, π] in float64 (the estimator's default prior)."""
    d = torch.float64
    return TruncatedNormal(torch.tensor(0.0, dtype=d), torch.tensor(math.pi / 4, dtype=d),
                           torch.tensor(-math.pi / 2, dtype=d), torch.tensor(math.pi, dtype=d))


class CompositeLikelihood:
    """A likelihood object :func:`estimate` accepts (``likelihood=``) that holds a given
    per-window :class:`ChebyshevLogLik` — a slice of a :class:`LaplaceLikelihood`'s
    interpolant or a composite (sum) of several windows' interpolants."""

    def __init__(self, interp: ChebyshevLogLik, laplace: str = "demo", degree: int | None = None,
                 regularised: torch.Tensor | None = None):
        self._interp = interp
        self.low, self.high = interp.low, interp.high
        self.laplace = laplace
        self.degree = int(degree if degree is not None else interp.coeffs.shape[1] - 1)
        n = len(interp)
        self.regularised = (torch.zeros(n, dtype=torch.bool) if regularised is None
                            else torch.as_tensor(regularised, dtype=torch.bool))

    def __len__(self):
        return len(self._interp)

    def interpolant(self) -> ChebyshevLogLik:
        return self._interp

    def __call__(self, alpha, with_grad: bool = True):
        return self._interp(alpha, with_grad)

    def diagnostics(self) -> dict:
        return {"regularised": np.flatnonzero(self.regularised.numpy()).tolist(),
                "n_regularised": int(self.regularised.sum()),
                "max_interp_error": float(self._interp.error.max()) if len(self) else 0.0}


def composite_loglik(interp: ChebyshevLogLik, sequences, lam: float = 1.0) -> ChebyshevLogLik:
    """Composite interpolants ``Σ_{j≤k} λ^{k−j} log L_{s_j}`` for every prefix of every sequence.

    ``sequences``: list of index arrays into ``interp`` (each a vehicle's windows in time
    order). Returns a :class:`ChebyshevLogLik` with one row per entry of the concatenated
    sequences, in that order (row for entry k of a sequence = its composite up to step k).
    """
    rows_c, rows_d, rows_e = [], [], []
    for seq in sequences:
        seq = torch.as_tensor(np.array(seq, dtype=np.int64))
        c, d, e = interp.coeffs[seq], interp.dcoeffs[seq], interp.error[seq]
        C, D, E = c.clone(), d.clone(), e.clone()
        for k in range(1, len(seq)):
            C[k] = lam * C[k - 1] + c[k]
            D[k] = lam * D[k - 1] + d[k]
            E[k] = lam * E[k - 1] + e[k]
        rows_c.append(C)
        rows_d.append(D)
        rows_e.append(E)
    return ChebyshevLogLik(torch.cat(rows_c), torch.cat(rows_d), interp.low, interp.high,
                           torch.cat(rows_e))


def _as_prior(prior) -> TruncatedNormal:
    if prior is None:
        return default_track_prior()
    if not isinstance(prior, TruncatedNormal):
        raise TypeError(f"prior must be a svo_infer.TruncatedNormal, found {type(prior).__name__}")
    if prior.batch_shape not in (torch.Size([]), torch.Size([1])):
        raise ValueError(f"track: the initial prior must be scalar (one for every vehicle), found batch "
                         f"shape {tuple(prior.batch_shape)}")
    d = torch.float64
    return TruncatedNormal(*(torch.as_tensor(float(getattr(prior, k).reshape(())), dtype=d)
                             for k in ("loc", "scale", "low", "high")))


def _expand(prior: TruncatedNormal, n: int) -> TruncatedNormal:
    return TruncatedNormal(prior.loc.expand(n).clone(), prior.scale.expand(n).clone(),
                           prior.low.expand(n).clone(), prior.high.expand(n).clone())


def _check_overlap(overlap):
    if overlap not in OVERLAPS:
        raise ValueError(f"track: overlap must be one of {OVERLAPS}, found {overlap!r}")


def _check_args(update, method, forget, forget_mode, hdi_prob, stride, window, overlap="share"):
    _check_overlap(overlap)
    if update not in UPDATES:
        raise ValueError(f"track: update must be one of {UPDATES}, found {update!r}")
    if method not in METHODS:
        raise ValueError(f"track: method must be one of {METHODS}, found {method!r}")
    if forget_mode not in FORGET_MODES:
        raise ValueError(f"track: forget_mode must be one of {FORGET_MODES}, found {forget_mode!r}")
    try:
        lam = float(forget)
    except (TypeError, ValueError):
        raise ValueError(f"track: forget must be a number in (0, 1], found {forget!r}") from None
    if not (0.0 < lam <= 1.0) or not math.isfinite(lam):
        raise ValueError(f"track: forget (λ) must lie in (0, 1], found {forget!r}")
    if not 0.0 < float(hdi_prob) < 1.0:
        raise ValueError(f"track: hdi_prob must lie in (0, 1), found {hdi_prob!r}")
    if int(stride) < 1:
        raise ValueError(f"track: stride must be ≥ 1, found {stride!r}")
    if int(window) < 2:
        raise ValueError(f"track: window must be ≥ 2 frames, found {window!r}")
    return lam


def overlap_weights(wins, seqs=None, overlap: str = "share") -> torch.Tensor | None:
    """Per-window likelihood powers (N,) of the ``overlap`` rule (module docstring); None for
    ``"count"``. ``seqs``: the windows of each track in time order (default: grouped by
    recording and vehicle)."""
    _check_overlap(overlap)
    if overlap == "count":
        return None
    seqs = _sequences(wins) if seqs is None else seqs
    H = wins.actions.shape[1]
    w = np.ones(len(wins))
    for s in seqs:
        steps = np.rint(np.diff(np.asarray(wins.t_end, np.float64)[s]) / wins.dt)
        w[s[1:]] = np.minimum(steps, H) / H
    return torch.as_tensor(w)


def _sequences(wins):
    """Per (recording, vehicle) the window indices in time order, in order of first appearance."""
    key = pd.DataFrame({"recording": np.asarray(wins.recording).astype(str),
                        "vehicle_id": np.asarray(wins.vehicle_id), "end": np.asarray(wins.end_frame),
                        "i": np.arange(len(wins))})
    seqs = []
    for _, g in key.groupby(["recording", "vehicle_id"], sort=False):
        seqs.append(g.sort_values("end")["i"].to_numpy())
    return seqs


def track(tracks: pd.DataFrame, vehicle_ids, window: int = 15, stride: int = 1,
          update: str = "forget", method: str = "hmc", prior: TruncatedNormal | None = None,
          forget: float = 0.9, forget_mode: str = "temper", reward=None, num_warmup: int = 200,
          num_samples: int = 200, num_chains: int = 4, seed: int = 0, progress: bool = True,
          return_idata: bool = False, hdi_prob: float = 0.9, num_warmup_next: int | None = None,
          laplace: str = "demo", degree: int = 32, grid_size: int = 512, desired_speed=None,
          actions: str = "both", overlap: str = "share"):
    """Sequential SVO posterior along the tracks of ``vehicle_ids``.

    Parameters
    ----------
    tracks : canonical track table (:mod:`svo_infer.data`); resampled to 5 Hz when its
        ``attrs["frame_rate"]`` is another rate.
    vehicle_ids : id or list of ids (an unknown id raises :class:`~svo_infer.data.DataError`).
    window, stride : frames per window (H = 15) and the step between window starts.
    update : ``"forget"`` (default), ``"exact"`` or ``"moment"`` (see the module docstring).
    method : ``"hmc"`` (default, the paper's sampler), ``"nuts"`` or ``"grid"`` (exact quadrature).
    prior : scalar :class:`TruncatedNormal`, the prior of every vehicle's first window
        (default TN(0, π/4) on [−π/2, π]).
    forget : λ ∈ (0, 1] of the ``forget`` rule (0.9: a memory of ~10 windows).
    forget_mode : ``"temper"`` (default; exponential forgetting of the likelihood product) or
        ``"inflate"`` (carried variance × 1/λ).
    reward : :class:`~svo_infer.reward.RewardModel` (default weights).
    num_warmup, num_samples, num_chains, seed, progress : sampler settings (see ``estimate``).
    num_warmup_next : warm-up of the recursive rules' later steps, which start from the previous
        posterior mean and step size (default ``max(50, num_warmup // 4)``).
    return_idata : also return a list of per-step :class:`arviz.InferenceData` (step k: the
        vehicles' k-th windows).
    hdi_prob : probability of the reported highest-density interval.
    laplace, degree, grid_size : likelihood settings (see :func:`~svo_infer.estimate`).
    desired_speed : passed to :func:`~svo_infer.data.windows`.
    actions : ``"both"`` or ``"longitudinal"`` (score longitudinal actions given the lateral
        ones; for data whose lateral motion is scripted, such as the bundled simulator samples).
    overlap : ``"share"`` (default; each window's likelihood raised to the power of its share
        of new actions, so that overlapping windows count every action once) or ``"count"``
        (the paper: every window counted in full). See the module docstring.

    Returns
    -------
    DataFrame, one row per vehicle per window, in (vehicle, time) order: ``recording,
    vehicle_id, step, start_frame, end_frame, t_end, mean, sd, hdi_low, hdi_high`` [rad],
    ``mean_deg, sd_deg, hdi_low_deg, hdi_high_deg``, ``r_hat, ess_bulk, ess_tail,
    divergences``, ``prior_loc, prior_scale`` (the carried prior of recursive rules; the
    initial prior otherwise), ``prior_clamped``, ``update, forget, forget_mode, method``,
    ``overlap, loglik_weight`` (the power of the window's likelihood).
    ``table.attrs["seconds"]`` is the wall time. With ``return_idata``: ``(table, [idata…])``.
    """
    from .data import resample
    from .data import windows as make_windows

    _check_args(update, method, forget, forget_mode, hdi_prob, stride, window, overlap)
    ids = [vehicle_ids] if np.isscalar(vehicle_ids) else list(vehicle_ids)
    if not ids:
        raise ValueError("track: no vehicle ids given")
    ids = list(dict.fromkeys(int(v) for v in ids))
    fr = tracks.attrs.get("frame_rate")
    if fr is None or abs(float(fr) - 5.0) > 1e-9:
        tracks = resample(tracks, hz=5)
    wins = make_windows(tracks, vehicle_id=ids, length=int(window), stride=int(stride),
                        desired_speed=desired_speed)
    return track_windows(wins, update=update, method=method, prior=prior, forget=forget,
                         forget_mode=forget_mode, reward=reward, num_warmup=num_warmup,
                         num_samples=num_samples, num_chains=num_chains, seed=seed,
                         progress=progress, return_idata=return_idata, hdi_prob=hdi_prob,
                         num_warmup_next=num_warmup_next, laplace=laplace, degree=degree, actions=actions,
                         grid_size=grid_size, overlap=overlap)


def track_windows(wins, update: str = "forget", method: str = "hmc", prior=None,
                  forget: float = 0.9, forget_mode: str = "temper", reward=None,
                  num_warmup: int = 200, num_samples: int = 200, num_chains: int = 4,
                  seed: int = 0, progress: bool = True, return_idata: bool = False,
                  hdi_prob: float = 0.9, num_warmup_next: int | None = None,
                  laplace: str = "demo", degree: int = 32, grid_size: int = 512,
                  likelihood: LaplaceLikelihood | None = None, actions: str = "both",
                  overlap: str = "share"):
    """:func:`track` on prebuilt :class:`~svo_infer.data.Windows` (grouped into sequences by
    recording and vehicle id, ordered by ``end_frame``); same parameters and result.
    ``likelihood``: a prebuilt :class:`LaplaceLikelihood` of exactly these windows."""
    t0 = time.perf_counter()
    lam = _check_args(update, method, forget, forget_mode, hdi_prob, 1, 2, overlap)
    if len(wins) == 0:
        raise ValueError("track: no windows")
    p0 = _as_prior(prior)
    low, high = float(p0.low), float(p0.high)
    if likelihood is None:
        likelihood = LaplaceLikelihood(wins, reward, laplace=laplace, low=low, high=high, degree=degree,
                                       actions=actions)
    elif len(likelihood.windows) != len(wins):
        raise ValueError(f"track: likelihood holds {len(likelihood.windows)} windows, given {len(wins)}")
    interp = likelihood.interpolant()  # the expensive part: once for all windows
    seqs = _sequences(wins)
    weights = overlap_weights(wins, seqs, overlap)
    if weights is not None:
        interp = interp.scaled(weights)
    diag = likelihood.diagnostics()
    if diag["n_regularised"]:
        labels = wins.ids()
        names = ", ".join(labels[i] for i in diag["regularised"][:8])
        warnings.warn(f"track: {diag['n_regularised']} window(s) had −H(α) not positive definite "
                      f"somewhere on the support and were regularised (eigenvalue floor): {names}",
                      stacklevel=2)
    W = int(num_warmup_next) if num_warmup_next is not None else max(50, int(num_warmup) // 4)
    common = dict(method=method, num_samples=num_samples, num_chains=num_chains, progress=False,
                  grid_size=grid_size, warn=False)
    recursive = update == "moment" or (update == "forget" and forget_mode == "inflate")
    step_of = np.empty(len(wins), np.int64)
    for s in seqs:
        step_of[s] = np.arange(len(s))
    K = int(step_of.max()) + 1

    if not recursive:
        # exact / tempered: closed-form targets, all vehicles and steps in one batched run
        lam_c = lam if update == "forget" else 1.0
        comp = composite_loglik(interp, seqs, lam_c)
        order = np.concatenate(seqs)
        reg = torch.zeros(len(order), dtype=torch.bool)
        for s, start in zip(seqs, np.cumsum([0] + [len(s) for s in seqs[:-1]]), strict=True):
            r = likelihood.regularised[torch.as_tensor(np.array(s))]
            reg[start:start + len(s)] = torch.cummax(r.long(), 0).values.bool()
        sub = CompositeLikelihood(comp, likelihood.laplace, likelihood.degree, reg)
        pr = _expand(p0, len(order))
        init = None
        if method in ("hmc", "nuts"):  # start the chains at the (quadrature) posterior mean
            init = grid_posterior(comp, pr, 256)[2].clamp(low + _EDGE, high - _EDGE)
        bar = tqdm(total=1, desc=f"{update}: {len(order)} windows in one run", disable=not progress,
                   leave=False)
        post = estimate(wins[order], prior=pr, likelihood=sub, num_warmup=num_warmup, seed=seed,
                        init=init, **common)
        bar.update(1)
        bar.close()
        table = post.summary(hdi_prob)
        table["prior_loc"] = float(p0.loc)
        table["prior_scale"] = float(p0.scale)
        table["prior_clamped"] = False
        table["step"] = step_of[order]
        table["_row"] = order
        parts = [(table, post)]
    else:
        loc = np.full(len(seqs), float(p0.loc))
        scale = np.full(len(seqs), float(p0.scale))
        prev_mean = np.full(len(seqs), np.nan)
        step_size = np.full(len(seqs), 1.0)
        clamped = np.zeros(len(seqs), bool)
        parts = []
        bar = tqdm(total=K, desc=f"{update} ({forget_mode}) steps", disable=not progress, leave=False)
        for k in range(K):
            act = np.array([i for i, s in enumerate(seqs) if len(s) > k])
            rows = np.array([seqs[i][k] for i in act])
            n = len(act)
            d = torch.float64
            pr = TruncatedNormal(torch.as_tensor(loc[act], dtype=d), torch.as_tensor(scale[act], dtype=d),
                                 torch.full((n,), low, dtype=d), torch.full((n,), high, dtype=d))
            sub = CompositeLikelihood(interp[torch.as_tensor(rows)], likelihood.laplace, likelihood.degree,
                                      likelihood.regularised[torch.as_tensor(rows)])
            kw = dict(common)
            if method == "hmc" and k > 0:  # reuse adaptation: previous mean and step size
                kw.update(init=torch.as_tensor(prev_mean[act]), num_warmup=W,
                          step_size=float(np.median(step_size[act])))
            else:
                kw.update(num_warmup=num_warmup)
            post = estimate(wins[rows], prior=pr, likelihood=sub, seed=seed + 7919 * k, **kw)
            tab = post.summary(hdi_prob)
            tab["prior_loc"], tab["prior_scale"] = loc[act], scale[act]
            tab["prior_clamped"] = clamped[act]
            tab["step"] = k
            tab["_row"] = rows
            parts.append((tab, post))
            # carry: moment-matched truncated normal of this posterior
            m = np.clip(post.mean, low + _EDGE, high - _EDGE)
            v = post.sd ** 2
            if update == "forget":
                v = v / lam
            vmax = max_truncated_normal_variance(torch.as_tensor(m), low, high).numpy()
            cap = _MAX_VAR_FRACTION * vmax
            clamped[act] = v > cap
            v = np.clip(v, 1e-12, cap)
            new_loc, new_scale = fit_truncated_normal(m, v, low, high)
            loc[act], scale[act] = new_loc.numpy(), new_scale.numpy()
            prev_mean[act] = m
            if method == "hmc":
                step_size[act] = post.sample_stats["step_size"][:, -1].mean(0)
            bar.update(1)
        bar.close()
        table = pd.concat([p[0] for p in parts], ignore_index=True)

    table["update"] = update
    table["forget"] = lam if update == "forget" else 1.0
    table["forget_mode"] = forget_mode if update == "forget" else ""
    table["overlap"] = overlap
    table["loglik_weight"] = (np.ones(len(wins)) if weights is None else weights.numpy())[table["_row"].to_numpy()]
    table["sd_deg"] = np.degrees(table["sd"])
    table = table.sort_values(["recording", "vehicle_id", "end_frame"], kind="stable",
                              key=None).reset_index(drop=True)
    # keep the vehicles in the order given / first seen
    first = {key: i for i, key in enumerate(
        dict.fromkeys(zip(np.asarray(wins.recording).astype(str)[[s[0] for s in seqs]],
                          np.asarray(wins.vehicle_id)[[s[0] for s in seqs]], strict=True)))}
    table["_o"] = [first[(str(r), v)] for r, v in zip(table["recording"], table["vehicle_id"], strict=True)]
    table = table.sort_values(["_o", "end_frame"], kind="stable").drop(columns="_o").reset_index(drop=True)
    front = ["recording", "vehicle_id", "step", "start_frame", "end_frame", "t_end", "mean", "sd",
             "hdi_low", "hdi_high", "mean_deg", "sd_deg", "hdi_low_deg", "hdi_high_deg", "r_hat",
             "ess_bulk", "ess_tail", "divergences"]
    table = table.drop(columns="_row")
    table = table[front + [c for c in table.columns if c not in front]]
    table.attrs["seconds"] = time.perf_counter() - t0
    table.attrs["hdi_prob"] = float(hdi_prob)
    _warn_diagnostics(table, method)
    if not return_idata:
        return table
    idatas = []
    for k in range(K):
        if recursive:
            idatas.append(parts[k][1].idata)
        else:
            post = parts[0][1]
            sel = np.flatnonzero(parts[0][0]["step"].to_numpy() == k)
            idatas.append(post[sel].idata)
    return table, idatas


def _warn_diagnostics(table, method):
    if method == "grid":
        return
    msgs = []
    div = table["divergences"].to_numpy() > 0
    rh = table["r_hat"].to_numpy() > RHAT_MAX
    ess = np.minimum(table["ess_bulk"], table["ess_tail"]).to_numpy() < ESS_MIN
    for what, m in (("divergent transitions", div), (f"R-hat > {RHAT_MAX}", rh), (f"ESS < {ESS_MIN:g}", ess)):
        if m.any():
            msgs.append(f"{int(m.sum())} of {len(table)} windows with {what}")
    if msgs:
        warnings.warn("track: " + "; ".join(msgs) + " (see the table's r_hat/ess/divergences columns)",
                      DiagnosticsWarning, stacklevel=3)
