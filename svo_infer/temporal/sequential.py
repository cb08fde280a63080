r"""Sequential SVO updates along tracks: each window's posterior is the next window's prior.

Windows of H frames slide along each vehicle's track (default stride one frame); step k is a
vehicle's k-th window (in time order). Update rules (DESIGN.md, "Sequential updates"):

``hmm`` (default)
    α(t) is a hidden Markov chain on a grid of the prior's support (:mod:`svo_infer.temporal.hmm`):
    at each step the driver keeps its α with probability 1 − ρ or redraws it from the prior
    (optionally plus a reflected random walk of scale τ); each step's emission is the
    first-action likelihood of that step's new action, so every action counts once. Exact
    forward filtering (the posterior of α_t given the actions up to t), backward smoothing
    (given the whole track) and the track's marginal likelihood, from which ρ (and τ) are
    learned. Measured on 24 switching receding-horizon tracks (docs/model.md): 90 % coverage
    0.88, against 0.77 for ``forget``, and 3× faster.
``exact``
    ``p_k(α) ∝ p_0(α) · Π_{j≤k} L_j(α)`` — the product of all window likelihoods so far.
``moment``
    The paper's Algorithm 1, step 3: the posterior of step k is summarised by its mean and
    variance, a truncated normal on the prior support with those moments
    (:func:`~svo_infer.model.distributions.fit_truncated_normal`) is the prior of step k + 1.
``paper``
    The paper's Algorithm 1 as published, for reproduction: ``moment`` with every window's
    likelihood counted in full (``overlap="count"``, whole-window scoring).
``forget``
    Like ``exact``/``moment``, but old evidence is discounted by λ = ``forget`` ∈ (0, 1] so
    that SVO that changes within an episode can be followed — a heuristic, not a model (the
    steady-state evidence is Σ λ^j/14 ≈ 0.71 of one window at λ = 0.9, so its bands are wider
    than one window's). Two modes:

    * ``Forget(mode="temper")`` (default): exponential forgetting of the likelihood product,
      ``p_k(α) ∝ p_0(α) · Π_{j≤k} L_j(α)^{λ^{k−j}}``, i.e. ``p_k ∝ p_0 · (p_{k−1}/p_0)^λ · L_k``
      (the previous posterior raised to the power λ, with the initial prior kept at full
      weight — "stabilised forgetting", so the carried belief never becomes flatter than
      the prior). The effective memory is ``1/(1 − λ)`` windows (10 at λ = 0.9).
    * ``Forget(mode="inflate")``: moment matching with the carried variance multiplied by 1/λ
      (clamped below the largest variance a truncated normal of that mean can have,
      counted in the ``prior_clamped`` column).

    ``Forget(lam=1)`` gives ``exact`` (temper) or ``moment`` (inflate).

Why ``hmm`` is the default: the true SVO of a merging driver changes within an episode (the
paper's case study); ``exact`` and ``moment`` weight the first window as much as the last, so
after a switch their mean stays near the old α for about as many windows as preceded the
switch (tests/temporal/test_sequential.py measures it); ``forget`` follows switches but its λ is not
learned and its bands are not calibrated; the HMM is a model of the switching, calibrated on
the simulator's switching drivers, and its ρ is learned from the data.

Implementation. Every window's ``log L_j(α)`` is a Chebyshev series on the prior support
(:class:`~svo_infer.model.likelihood.ChebyshevLogLik`), so products of likelihoods are sums of
coefficient tables: the composite log-likelihood of step k is ``C_k = λ C_{k−1} + c_k``
(λ = 1 for ``exact``; :meth:`~svo_infer.model.likelihood.WindowLikelihood.composite`). Because the
``exact`` and ``temper`` targets do not depend on the previous step's draws, the steps of all
vehicles are sampled in one batched :func:`~svo_infer.infer.estimate.estimate` call (one window of
the plate per vehicle and step). ``moment`` and ``inflate`` are recursive: one ``estimate``
call per step, batched over the vehicles at that step, with the sampler warm-started from the
previous step (:meth:`~svo_infer.infer.samplers.Sampler.warm_start`: for HMC the previous posterior
mean, adapted step size and a shorter warm-up). The likelihood of all windows is built once.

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

import time
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from svo_infer.infer.checks import misfit, pit_values, serial_correlation, serial_temper
from svo_infer.infer.estimate import build_likelihood, estimate
from svo_infer.infer.grid import grid_posterior
from svo_infer.infer.posterior import ESS_MIN, RHAT_MAX, DiagnosticsWarning, Posterior
from svo_infer.infer.samplers import Sampler, as_sampler
from svo_infer.model.distributions import (
    TruncatedNormal,
    fit_truncated_normal,
    max_truncated_normal_variance,
)
from svo_infer.model.likelihood import LikelihoodSpec, WindowLikelihood
from svo_infer.model.priors import as_prior
from svo_infer.model.reward import RewardModel
from svo_infer.temporal.updates import (
    FORGET_MODES,
    HMM,
    OVERLAPS,
    UPDATE_RULES,
    Forget,
    Paper,
    UpdateRule,
    as_update,
)

__all__ = ["track", "track_windows", "TrackResult", "UPDATES", "FORGET_MODES", "OVERLAPS", "overlap_weights"]

UPDATES = tuple(UPDATE_RULES)
_MAX_VAR_FRACTION = 0.99  # carried variance cap, fraction of the TN maximum for that mean (fits are
# well conditioned up to ~0.995; beyond, the near-exponential limit loses digits)
_EDGE = 1e-3  # [rad] carried means are kept this far inside the support


@dataclass
class TrackResult:
    """What :func:`track` returns.

    table : DataFrame, one row per vehicle per window in (vehicle, time) order (columns in
        :func:`track`'s docstring); ``table.attrs`` holds ``seconds`` and ``hdi_prob``.
    posterior : :class:`~svo_infer.infer.posterior.Posterior` whose window k is the table's row k
        (the sequential posterior at that window); ``idata`` is its ArviZ InferenceData.
    marginals : only for ``update="hmm"`` (:mod:`svo_infer.temporal.hmm`): dict with ``grid`` (G,) α
        [rad], ``weights`` (G,) cell weights [rad], ``filtered`` and ``smoothed`` (N_rows, G)
        densities [1/rad] in the table's row order, ``smoothed_modes`` / ``filtered_modes``
        (lists of arrays of mode positions [rad]) and their ``*_mode_masses``; None otherwise.
    """

    table: pd.DataFrame
    posterior: Posterior
    marginals: dict | None = None

    @property
    def idata(self):
        """ArviZ InferenceData of every (vehicle, window) row, dims (chain, draw, window)."""
        return self.posterior.idata

    def step(self, k: int) -> Posterior:
        """The posteriors of every vehicle's k-th window (0-based)."""
        return self.posterior[np.flatnonzero(self.table["step"].to_numpy() == k)]


def overlap_weights(wins, seqs=None, overlap: str = "share") -> torch.Tensor | None:
    """Per-window likelihood powers (N,) of the ``overlap`` rule (module docstring); None for
    ``"count"``. ``seqs``: the windows of each track in time order (default: grouped by
    recording and vehicle)."""
    if overlap not in OVERLAPS:
        raise ValueError(f"track: overlap must be one of {OVERLAPS}, found {overlap!r}")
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


def track(tracks: pd.DataFrame, vehicle_ids, *, length: int = 15, stride: int = 1,
          desired_speed=None, neighbour_motion: str = "observed", update: UpdateRule | str | None = None,
          hdi_prob: float = 0.9,
          prior: TruncatedNormal | None = None, reward: RewardModel | None = None,
          likelihood: LikelihoodSpec | None = None, sampler: Sampler | str | None = None,
          seed: int = 0, progress: bool = True, serial: str | None = "check", **legacy) -> TrackResult:
    """Sequential SVO posterior along the tracks of ``vehicle_ids``.

    Parameters
    ----------
    tracks : canonical track table (:mod:`svo_infer.data`); resampled to 5 Hz when its
        ``attrs["frame_rate"]`` is another rate.
    vehicle_ids : id or list of ids, or ``(recording, id)`` pairs (an unknown id raises
        :class:`~svo_infer.data.DataError`).
    length, stride : frames per window (H = 15) and the step between window starts [frames].
    desired_speed, neighbour_motion : passed to :func:`~svo_infer.data.windows`.
    update : an update rule (:mod:`svo_infer.temporal.updates`) carrying its options:
        :class:`~svo_infer.temporal.updates.HMM` (default; α(t) as a hidden Markov chain,
        ``HMM(rho=None, tau=0.0, grid_size=192, mode_share=0.1, rho_prior=SwitchPrior())``), ``Forget(lam, mode, overlap)``,
        ``Exact(overlap)``, ``Moment(overlap)`` or ``Paper()`` (the paper's Algorithm 1), or one of
        their names (``"hmm"``, ``"forget"``, ``"exact"``, ``"moment"``, ``"paper"``) for the
        defaults; see the module docstring. ``overlap``: ``"share"`` (default; each window's
        likelihood raised to the power of its share of new actions, so that every action counts
        once) or ``"count"`` (the paper: every window counted in full).
    hdi_prob : probability of the reported highest-density interval.
    prior : scalar :class:`TruncatedNormal`, the prior of every vehicle's first window
        (default TN(0, π/4) on [−π/2, π]).
    reward, likelihood : the likelihood (:class:`~svo_infer.model.likelihood.LikelihoodSpec`).
    sampler : :class:`~svo_infer.infer.samplers.Sampler` or name for the rules that sample
        (default ``"grid"``, exact); :class:`HMM` is exact on its own grid and takes none (a
        sampler other than ``"grid"`` given with it raises ValueError).
    seed, progress : as in :func:`~svo_infer.estimate`.
    serial : first-action scoring only: ``"check"`` (default) adds the serial-dependence check of
        each vehicle's residuals (:func:`~svo_infer.infer.checks.serial_correlation`, at α given the
        whole track: the HMM's smoothed means, else the last row's mean: columns ``serial_r1,
        serial_p, misfit_serial``, per vehicle on each of its rows); ``"adjust"`` also
        tempers each vehicle's likelihood by its AR(1) effective sample-size factor
        (:func:`~svo_infer.infer.checks.serial_temper`, column ``serial_temper``) and refits — the
        bands then allow for the dependence the check measured; the check columns (PITs, serial)
        stay those of the untempered fit; ``None``: neither.
    **legacy : the flat keywords of earlier releases (``forget, forget_mode, overlap, rho, tau,
        grid_size, mode_share``), deprecated: folded into the rule; one that does not apply to
        the rule raises ValueError.

    Returns
    -------
    TrackResult
        ``.table``: one row per vehicle per window, in (vehicle, time) order: ``recording,
        vehicle_id, step, start_frame, end_frame, t_end, mean, sd, hdi_low, hdi_high`` [rad],
        ``mean_deg, sd_deg, hdi_low_deg, hdi_high_deg``, ``r_hat, ess_bulk, ess_tail,
        divergences``, ``prior_loc, prior_scale`` (the carried prior of recursive rules; the
        initial prior otherwise), ``prior_clamped``, ``update, forget, forget_mode, sampler``,
        ``overlap, loglik_weight`` (the power of the window's likelihood); the checks ``pit, misfit``
        (and ``pit_track*``) and, with first-action scoring, ``serial_r1, serial_p, misfit_serial``
        (and ``serial_temper`` with ``serial="adjust"``); ``table.attrs["serial"]`` says which;
        ``.posterior`` / ``.idata``: the posterior of every row.
    """
    from svo_infer.data import resample
    from svo_infer.data import windows as make_windows

    if int(length) < 2:
        raise ValueError(f"track: length must be ≥ 2 frames, found {length!r}")
    if int(stride) < 1:
        raise ValueError(f"track: stride must be ≥ 1, found {stride!r}")
    ids = [vehicle_ids] if np.isscalar(vehicle_ids) or isinstance(vehicle_ids, tuple) else list(vehicle_ids)
    if not ids:
        raise ValueError("track: no vehicle ids given")
    ids = list(dict.fromkeys(v if isinstance(v, tuple) else int(v) for v in ids))
    fr = tracks.attrs.get("frame_rate")
    if fr is None or abs(float(fr) - 5.0) > 1e-9:
        tracks = resample(tracks, hz=5)
    wins = make_windows(tracks, vehicle_id=ids, length=int(length), stride=int(stride),
                        desired_speed=desired_speed, neighbour_motion=neighbour_motion)
    return track_windows(wins, update=as_update(update, legacy, "track"), hdi_prob=hdi_prob,
                         prior=prior, reward=reward, likelihood=likelihood, sampler=sampler, seed=seed,
                         progress=progress, serial=serial)


def track_windows(wins, *, update: UpdateRule | str | None = None, hdi_prob: float = 0.9,
                  prior: TruncatedNormal | None = None, reward: RewardModel | None = None,
                  likelihood: LikelihoodSpec | WindowLikelihood | None = None,
                  sampler: Sampler | str | None = None, seed: int = 0, progress: bool = True,
                  serial: str | None = "check", **legacy) -> TrackResult:
    """:func:`track` on prebuilt :class:`~svo_infer.data.Windows` (grouped into sequences by
    recording and vehicle id, ordered by ``end_frame``); same parameters and result.
    ``likelihood`` may also be a prebuilt likelihood of exactly these windows.

    ``update=HMM(...)`` (:mod:`svo_infer.temporal.hmm`): α_t is a hidden Markov chain on a
    ``grid_size``-point grid of the prior's support, kernel ``(1 − ρ) K_τ + ρ p_0`` (stay/switch
    to a fresh prior draw, optional reflected random walk of scale ``tau`` [rad/step]); exact
    filtering and smoothing; ``rho=None`` learns ρ: integrated out under ``HMM(rho_prior=...)``
    (default :class:`~svo_infer.temporal.hmm.prior.SwitchPrior`, a driver changes SVO about once per
    10–60 s), or with ``rho_prior=None`` by the tracks' summed marginal likelihood
    (:func:`svo_infer.temporal.hmm.fit_rho`); ``tau=None`` learns τ with it
    (:func:`svo_infer.temporal.hmm.fit_rho_tau`). Needs first-action scoring (``likelihood=None``
    uses the default spec with ``scoring="first-action"``; another scoring raises ValueError).
    The table's ``mean, sd, hdi_*`` are of the smoothed marginal, ``filt_*`` of the filtered one,
    plus ``map, hdi_set, hdi_n, n_modes, modes`` (modes holding ≥ ``mode_share``),
    ``track_loglik``, ``rho, tau`` (with a ρ prior also ``rho_low, rho_high``, its posterior
    interval); ``table.attrs`` holds ``rho, tau, loglik`` (per track), ``rho_posterior`` and
    the rest of the fit; ``result.marginals`` the grid densities."""
    t0 = time.perf_counter()
    rule = as_update(update, legacy, "track")
    if not 0.0 < float(hdi_prob) < 1.0:
        raise ValueError(f"track: hdi_prob must lie in (0, 1), found {hdi_prob!r}")
    if serial not in SERIAL_MODES:
        raise ValueError(f"track: serial must be one of {SERIAL_MODES}, found {serial!r}")
    if serial == "adjust":
        return _track_adjusted(wins, rule, hdi_prob, prior, reward, likelihood, sampler, seed, progress, t0)
    if not rule.uses_sampler and sampler not in (None, "grid"):
        raise ValueError(f"track: update={type(rule).__name__}() is exact on its own α grid and takes no "
                         f"sampler (found sampler={sampler!r}); its grid is HMM(grid_size=...)")
    label = rule.name
    lam = float(rule.lam) if isinstance(rule, Forget) else 1.0
    forget_mode = rule.mode if isinstance(rule, Forget) else "temper"
    overlap = getattr(rule, "overlap", "share")
    update = "moment" if isinstance(rule, Paper) else rule.name
    if isinstance(rule, Paper):  # Algorithm 1: moment-matched TN prior, every window counted in full
        if isinstance(likelihood, LikelihoodSpec) and likelihood.scoring != "window":
            raise ValueError("track: update='paper' scores whole windows (the paper's likelihood); found "
                             f"scoring={likelihood.scoring!r}")
        if likelihood is None:  # the paper's algorithm on the paper's likelihood
            likelihood = LikelihoodSpec.paper(**({} if reward is None else {"reward": reward}))
            reward = None
        overlap = "count"
    sampler = as_sampler("grid" if sampler is None else sampler, "track")
    if len(wins) == 0:
        raise ValueError("track: no windows")
    p0 = as_prior(prior, scalar=True, where="track")
    low, high = float(p0.low), float(p0.high)
    if isinstance(rule, HMM):
        return _track_hmm(wins, p0, likelihood, reward, hdi_prob, rule, seed, t0, serial)
    lik = build_likelihood(wins, likelihood, reward, low, high, where="track")
    lik.interpolant()  # the expensive part: once for all windows
    seqs = _sequences(wins)
    first_action = getattr(lik, "scoring", "window") == "first-action"
    # first-action scoring counts each window's own first action: every action once, no weights
    weights = None if first_action else overlap_weights(wins, seqs, overlap)
    scored = lik if weights is None else lik.scaled(weights)
    _warn_likelihood(lik, wins)
    common = dict(progress=False, warn=False)
    recursive = update == "moment" or (update == "forget" and forget_mode == "inflate")
    step_of = np.empty(len(wins), np.int64)
    for s in seqs:
        step_of[s] = np.arange(len(s))
    K = int(step_of.max()) + 1

    if not recursive:
        # exact / tempered: closed-form targets, all vehicles and steps in one batched run
        comp = scored.composite(seqs, lam if update == "forget" else 1.0)
        order = np.concatenate(seqs)
        pr = as_prior(p0, len(order))
        run = sampler
        if sampler.mcmc:  # start the chains at the (quadrature) posterior mean
            run = sampler.with_init(grid_posterior(comp, pr, 256)[2].clamp(low + _EDGE, high - _EDGE))
        bar = tqdm(total=1, desc=f"{update}: {len(order)} windows in one run", disable=not progress,
                   leave=False)
        post = estimate(wins[order], prior=pr, likelihood=comp, sampler=run, seed=seed, **common)
        bar.update(1)
        bar.close()
        table = post.summary(hdi_prob)
        table["prior_loc"] = float(p0.loc)
        table["prior_scale"] = float(p0.scale)
        table["prior_clamped"] = False
        table["step"] = step_of[order]
        table["_row"] = order
        # the composite's PITs are of the prefix's summed statistic (χ² for first-action scoring only)
        ren = {k: k.replace("pit", "pit_track").replace("misfit", "misfit_track")
               for k in ("pit", "misfit", "pit_mixed", "misfit_mixed") if k in table}
        table = table.rename(columns=ren)
        if not first_action:
            table = table.drop(columns=list(ren.values()))
        _own_pit(table, lik, order, post)
        posts = [post]
    else:
        loc = np.full(len(seqs), float(p0.loc))
        scale = np.full(len(seqs), float(p0.scale))
        clamped = np.zeros(len(seqs), bool)
        parts, posts = [], []
        run = sampler
        bar = tqdm(total=K, desc=f"{update} ({forget_mode}) steps", disable=not progress, leave=False)
        for k in range(K):
            act = np.array([i for i, s in enumerate(seqs) if len(s) > k])
            rows = np.array([seqs[i][k] for i in act])
            n = len(act)
            d = torch.float64
            pr = TruncatedNormal(torch.as_tensor(loc[act], dtype=d), torch.as_tensor(scale[act], dtype=d),
                                 torch.full((n,), low, dtype=d), torch.full((n,), high, dtype=d))
            post = estimate(wins[rows], prior=pr, likelihood=scored.subset(rows), sampler=run,
                            seed=seed + 7919 * k, **common)
            tab = post.summary(hdi_prob)
            tab["prior_loc"], tab["prior_scale"] = loc[act], scale[act]
            tab["prior_clamped"] = clamped[act]
            tab["step"] = k
            tab["_row"] = rows
            tab = tab.drop(columns=[c for c in ("pit_mixed", "misfit_mixed") if c in tab])
            _own_pit(tab, lik, rows, post)
            parts.append(tab)
            posts.append(post)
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
            run = sampler.warm_start(post)  # the next step starts from this one
            bar.update(1)
        bar.close()
        table = pd.concat(parts, ignore_index=True)

    table["update"] = label
    table["forget"] = lam if update == "forget" else 1.0
    table["forget_mode"] = forget_mode if update == "forget" else ""
    table["overlap"] = "first-action" if first_action else overlap
    if first_action:  # the scored (first) action of a window is at its first frame
        table["t_action"] = table["t_end"] - int(wins.actions.shape[1]) * float(wins.dt)
    censored = getattr(lik, "censored", None)
    if censored is not None and bool(censored.any()):
        table["censored"] = censored.numpy()[table["_row"].to_numpy()]
    serial_info = _serial_columns(table, lik, wins, seqs) if serial == "check" else "not run (serial=None)"
    table["loglik_weight"] = (np.ones(len(wins)) if weights is None else weights.numpy())[table["_row"].to_numpy()]
    table["sd_deg"] = np.degrees(table["sd"])
    table = table.rename(columns={"method": "sampler"})
    table["_pos"] = np.arange(len(table))
    # vehicles in the order given / first seen, then time
    first = {key: i for i, key in enumerate(
        dict.fromkeys(zip(np.asarray(wins.recording).astype(str)[[s[0] for s in seqs]],
                          np.asarray(wins.vehicle_id)[[s[0] for s in seqs]], strict=True)))}
    table["_o"] = [first[(str(r), v)] for r, v in zip(table["recording"], table["vehicle_id"], strict=True)]
    table = table.sort_values(["_o", "end_frame"], kind="stable").reset_index(drop=True)
    posterior = _concat(posts)[table["_pos"].to_numpy()]
    front = ["recording", "vehicle_id", "step", "start_frame", "end_frame", "t_end", "mean", "sd",
             "hdi_low", "hdi_high", "mean_deg", "sd_deg", "hdi_low_deg", "hdi_high_deg", "r_hat",
             "ess_bulk", "ess_tail", "divergences"]
    table = table.drop(columns=["_row", "_o", "_pos"])
    table = table[front + [c for c in table.columns if c not in front]]
    table.attrs["seconds"] = time.perf_counter() - t0
    table.attrs["hdi_prob"] = float(hdi_prob)
    table.attrs["serial"] = serial_info
    if sampler.mcmc:
        _warn_diagnostics(table)
    return TrackResult(table=table, posterior=posterior)


SERIAL_MODES = ("check", "adjust", None)
_UNTEMPERED_COLUMNS = ("pit", "misfit", "pit_mixed", "misfit_mixed", "pit_track", "misfit_track", "pit_track_mixed",
                  "misfit_track_mixed", "serial_r1", "serial_p", "misfit_serial", "censored")


def _serial_columns(table, lik, wins, seqs, smoothed: bool = False) -> str:
    """Columns ``serial_r1, serial_p, misfit_serial`` (each vehicle's whole track, on each of its
    rows) from the whitened first-action residuals (:func:`~svo_infer.infer.checks.serial_correlation`)
    at α given the whole track: each step's smoothed mean (``smoothed``, the HMM) or the mean of the
    vehicle's last row (the other rules: a prefix's posterior drifts along the track, and residuals at
    a drifting α would read as dependent), in place; ``table`` still carries ``_row`` (the window of
    each row). Returns what was done, for ``table.attrs["serial"]``."""
    if getattr(lik, "scoring", None) != "first-action" or not hasattr(lik, "first_action_residuals"):
        return "not available: needs a first-action likelihood built from the windows (LikelihoodSpec)"
    rows = table["_row"].to_numpy()
    seq_of = np.empty(len(wins), np.int64)
    for i, s in enumerate(seqs):
        seq_of[s] = i
    alpha = np.zeros(len(wins))  # (every window has a row)
    alpha[rows] = table["mean"].to_numpy()
    if not smoothed:  # each vehicle's last row, on all of its windows
        alpha = alpha[np.array([s[-1] for s in seqs])][seq_of]
    z = lik.first_action_residuals(alpha).numpy()
    res = serial_correlation(z, seqs, np.asarray(wins.start_frame))
    k = seq_of[rows]
    table["serial_r1"], table["serial_p"] = res["serial_r1"][k], res["serial_p"][k]
    table["misfit_serial"] = res["misfit_serial"][k]
    return "check"


def _track_adjusted(wins, rule, hdi_prob, prior, reward, likelihood, sampler, seed, progress, t0) -> TrackResult:
    """``track(serial="adjust")``: a checked fit, then each vehicle's likelihood raised to its
    :func:`~svo_infer.infer.checks.serial_temper` power and refitted (one likelihood built)."""
    if isinstance(rule, Paper):
        raise ValueError("track: serial='adjust' tempers by the serial check of first-action scoring; "
                         "update='paper' scores whole windows (the paper's likelihood)")
    p0 = as_prior(prior, scalar=True, where="track")
    lik = build_likelihood(wins, likelihood, reward, float(p0.low), float(p0.high), where="track")
    common = dict(update=rule, hdi_prob=hdi_prob, prior=p0, sampler=sampler, seed=seed, progress=progress)
    first = track_windows(wins, likelihood=lik, serial="check", **common)
    t1 = first.table
    if "serial_r1" not in t1:
        raise ValueError(f"track: serial='adjust' tempers by the serial check, which is {t1.attrs['serial']}")
    lam_rows = serial_temper(t1["serial_r1"].to_numpy())  # one value per vehicle, on each of its rows
    lam_of = pd.Series(lam_rows, index=pd.MultiIndex.from_arrays([t1["recording"].astype(str), t1["vehicle_id"]]))
    lam_of = lam_of[~lam_of.index.duplicated()]
    at = pd.MultiIndex.from_arrays([np.asarray(wins.recording).astype(str), np.asarray(wins.vehicle_id)])
    power = torch.as_tensor(lam_of.reindex(at).to_numpy(np.float64), dtype=torch.float64)
    if bool(torch.isnan(power).any()):  # pragma: no cover - every window's vehicle has rows in the checked pass
        raise RuntimeError("track: a window's vehicle has no row in the checked pass")
    second = track_windows(wins, likelihood=lik.scaled(power), serial=None, **common)
    t2 = second.table
    keys = ["recording", "vehicle_id", "end_frame"]
    if not t1[keys].equals(t2[keys]):  # pragma: no cover - both passes order rows alike
        raise RuntimeError("track: the tempered pass's rows differ from the checked pass's")
    for c in _UNTEMPERED_COLUMNS:  # the checks are of the model as stated, not of its tempered power
        if c in t1:
            t2[c] = t1[c].to_numpy()
        elif c in t2:
            t2 = t2.drop(columns=c)
    t2["serial_temper"] = lam_rows  # (the rows of both passes are in the same order)
    t2.attrs.update({k: v for k, v in t1.attrs.items() if k not in t2.attrs})
    t2.attrs["serial"] = "adjust"
    t2.attrs["seconds"] = time.perf_counter() - t0
    post = second.posterior
    for c in ("pit", "misfit"):
        if c in t1 and c in post.extra:
            post.extra[c] = t1[c].to_numpy()
    return TrackResult(table=t2, posterior=post, marginals=second.marginals)


def _own_pit(table, lik, rows, post):
    """Columns ``pit``, ``misfit`` of each row's own window (its unweighted likelihood parts) under
    the row's posterior draws of α (and β: a track's prefix shares one), in place."""
    parts = lik.parts().subset(torch.as_tensor(np.asarray(rows, np.int64)))
    n = len(post)
    pit = pit_values(parts, post.draws.reshape(-1, n), post.variables.get("beta"))
    table["pit"], table["misfit"] = pit, misfit(pit)


def _warn_likelihood(lik, wins):
    """Warn about windows whose likelihood was regularised or whose support was restricted."""
    diag = lik.diagnostics()
    labels = wins.ids()
    if diag["n_regularised"]:
        names = ", ".join(labels[i] for i in diag["regularised"][:8])
        warnings.warn(f"track: {diag['n_regularised']} window(s) had −H(α) not positive definite "
                      f"somewhere on the support and were regularised (eigenvalue floor): {names}",
                      stacklevel=3)
    if diag.get("n_restricted"):
        names = ", ".join(labels[i] for i in diag["restricted"][:8])
        warnings.warn(f"track: {diag['n_restricted']} window(s) have α where −H(α) is not positive definite: "
                      f"the MaxEnt law does not exist there, their likelihood is 0 and α's support is "
                      f"restricted: {names}", stacklevel=3)


def _track_hmm(wins, p0, likelihood, reward, hdi_prob, rule, seed, t0, serial="check"):
    """The ``update="hmm"`` branch of :func:`track_windows` (see :mod:`svo_infer.temporal.hmm`)."""
    from svo_infer.model.likelihood import as_spec
    from svo_infer.temporal.hmm.tracking import track_hmm

    if likelihood is None:
        likelihood = as_spec(None, reward, "track").replace(scoring="first-action")
        reward = None
    if isinstance(likelihood, LikelihoodSpec) and likelihood.scoring != "first-action":
        raise ValueError("track: update='hmm' needs LikelihoodSpec(scoring='first-action') (each step's "
                         f"emission is the likelihood of its new action), found scoring={likelihood.scoring!r}")
    lik = build_likelihood(wins, likelihood, reward, float(p0.low), float(p0.high), where="track")
    _warn_likelihood(lik, wins)
    seqs = _sequences(wins)
    table, marg, attrs, post = track_hmm(wins, lik, seqs, p0, rho=rule.rho, tau=rule.tau, hdi_prob=hdi_prob,
                                         grid_size=rule.grid_size, mode_share=rule.mode_share, seed=seed,
                                         rho_prior=rule.rho_prior, tastes=rule.tastes_rule)
    table["update"] = "hmm"
    table["forget"] = 1.0
    table["forget_mode"] = ""
    table["overlap"] = "first-action"
    table["loglik_weight"] = 1.0
    first = {key: i for i, key in enumerate(
        dict.fromkeys(zip(np.asarray(wins.recording).astype(str)[[s[0] for s in seqs]],
                          np.asarray(wins.vehicle_id)[[s[0] for s in seqs]], strict=True)))}
    table["_o"] = [first[(str(r), v)] for r, v in zip(table["recording"], table["vehicle_id"], strict=True)]
    table = table.sort_values(["_o", "end_frame"], kind="stable").reset_index(drop=True)
    pos = table["_row"].to_numpy()
    serial_info = (_serial_columns(table, lik, wins, seqs, smoothed=True) if serial == "check"
                   else "not run (serial=None)")
    table = table.drop(columns=["_row", "_o"])
    for k in ("filtered", "smoothed"):
        marg[k] = marg[k][pos]
    for k in ("smoothed_modes", "smoothed_mode_masses", "filtered_modes", "filtered_mode_masses"):
        marg[k] = [marg[k][i] for i in pos]
    table.attrs.update(attrs)
    table.attrs["serial"] = serial_info
    table.attrs["seconds"] = time.perf_counter() - t0
    table.attrs["hdi_prob"] = float(hdi_prob)
    return TrackResult(table=table, posterior=post[pos], marginals=marg)


def _concat(posts: list[Posterior]) -> Posterior:
    """One posterior of the windows of several (same chains × draws, same sampler)."""
    if len(posts) == 1:
        return posts[0]

    def cat(key, get):
        vals = [get(p) for p in posts]
        return None if vals[0] is None else np.concatenate(vals, axis=-1)

    first = posts[0]
    stats = {k: np.concatenate([p.sample_stats[k] for p in posts], -1) for k in first.sample_stats}
    extra = {k: np.concatenate([p.extra[k] for p in posts], -1) for k in first.extra}
    pparams = {k: np.concatenate([p.prior_params[k] for p in posts]) for k in first.prior_params}
    em = None
    if first.exact_moments is not None:
        em = tuple(np.concatenate([np.asarray(p.exact_moments[i]) for p in posts]) for i in range(2))
    grid = None
    if first.grid is not None:
        grid = tuple(np.concatenate([p.grid[i] for p in posts], 0) for i in range(2))
    variables = {k: np.concatenate([p.variables[k] for p in posts], -1) for k in first.variables}
    return Posterior(cat("draws", lambda p: p.draws), pd.concat([p.meta for p in posts], ignore_index=True),
                     stats, cat("prior", lambda p: p.prior_draws), pparams, first.method, em, extra,
                     first.attrs, grid=grid, variables=variables)


def _warn_diagnostics(table):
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
