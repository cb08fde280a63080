"""The HMM update of :func:`~svo_infer.temporal.sequential.track_windows`: emissions from a first-action
likelihood, ρ/τ fitted, smoothed and filtered marginals summarised into the track table."""

from __future__ import annotations

import math

import numpy as np
import torch

from svo_infer.infer.checks import chi2_cdf, folded_summary, misfit, sign_unidentified
from svo_infer.model.distributions import TruncatedNormal
from svo_infer.model.likelihood.nuisance import integrate_stats
from svo_infer.temporal.hmm.filtering import beta_forward_backward, forward_backward
from svo_infer.temporal.hmm.fitting import fit_rho, fit_rho_tau
from svo_infer.temporal.hmm.kernel import HMMKernel, alpha_grid
from svo_infer.temporal.hmm.prior import SwitchPrior, integrate_rho
from svo_infer.temporal.hmm.regimes import RegimeEngine, raw_grid_terms, segment_terms
from svo_infer.temporal.hmm.summaries import summarise_marginals

__all__ = ["track_hmm"]

_F64 = torch.float64
_LOG2PI = math.log(2 * math.pi)


# ---------------------------------------------------------------------------- tracks
def _meta(wins):
    import pandas as pd

    return pd.DataFrame(
        {
            "recording": np.asarray(wins.recording).astype(str),
            "vehicle_id": np.asarray(wins.vehicle_id),
            "start_frame": np.asarray(wins.start_frame),
            "end_frame": np.asarray(wins.end_frame),
            "t_end": np.asarray(wins.t_end, np.float64),
        }
    )


def track_hmm(
    wins,
    lik,
    seqs,
    prior: TruncatedNormal,
    *,
    rho=None,
    tau: float = 0.0,
    hdi_prob: float = 0.9,
    grid_size: int = 192,
    mode_share: float = 0.1,
    n_beta: int = 48,
    rho_bounds=(1e-6, 0.5),
    n_draws: int = 1000,
    seed: int = 0,
    rho_prior: SwitchPrior | None = None,
    tastes: str = "step",
):
    """The ``update="hmm"`` rule of :func:`~svo_infer.temporal.sequential.track_windows`.

    Parameters
    ----------
    wins : :class:`~svo_infer.data.Windows` (N windows; stride-1 windows of each track, so that
        window k's first action is the track's action k).
    lik : first-action :class:`~svo_infer.model.likelihood.WindowLikelihood` of ``wins``.
    seqs : list of (T_b,) window indices per track in time order.
    prior : scalar TruncatedNormal, the law of α_0 and of every switch.
    rho : switch probability per step, or None to learn it: integrated out under ``rho_prior``
        (:func:`~svo_infer.temporal.hmm.prior.integrate_rho`), or, with ``rho_prior=None``, by
        maximum marginal likelihood (:func:`fit_rho`).
    tau : random-walk scale [rad/step] (0: stay/switch only; None: learned with ρ by
        :func:`fit_rho_tau`, which needs ``rho=None``; with a ``rho_prior`` that search maximises
        the log likelihood plus ρ's log prior, then ρ is integrated out at the chosen τ).
    rho_prior : :class:`~svo_infer.temporal.hmm.prior.SwitchPrior` (converted to a Beta law on ρ
        with the windows' step ``wins.dt``) or None (maximum likelihood).
    hdi_prob, mode_share : see :func:`summarise_marginals`.
    grid_size : G.
    n_beta : β nodes per stage (with a rationality prior).
    rho_bounds : search interval of ρ.
    n_draws : iid draws per row from the smoothed marginal (the result's ``posterior``).
    seed : for those draws.
    tastes : with integrated tastes (the likelihood's ``nuisance``), ``"step"``: each step's ν
        integrated separately (the emission Q', L' of the window), or ``"regime"``: one ν per
        regime (between switches), redrawn with α at a switch and integrated in closed form over
        the regime (:mod:`svo_infer.temporal.hmm.regimes`; needs ``tau = 0``).

    Returns
    -------
    table (DataFrame in window order), marginals (dict), posterior (Posterior)
    """
    import pandas as pd

    from svo_infer.infer.grid import grid_draws
    from svo_infer.infer.posterior import Posterior

    if getattr(lik, "scoring", None) != "first-action":
        raise ValueError(
            "track: update='hmm' needs a first-action likelihood (each step's emission is the "
            "likelihood of that step's new action): use LikelihoodSpec(scoring='first-action'); "
            f"found scoring={getattr(lik, 'scoring', None)!r}"
        )
    if tastes not in ("regime", "step"):
        raise ValueError(f"track: HMM tastes must be 'regime' (one ν per regime) or 'step', found {tastes!r}")
    grid = alpha_grid(prior, grid_size)
    G = len(grid)
    N = len(wins)
    parts = lik.parts()
    a = grid.points[:, None].expand(G, N)
    shared = tastes == "regime" and parts.nuisance is not None
    if shared and (tau is None or tau > 0):
        raise ValueError("track: HMM(tastes='regime') needs tau=0 (regimes are constant between switches); "
                         "use tastes='step' with a random walk")
    with torch.no_grad():
        if shared:  # the interpolants evaluated once: raw parts for the regimes, each step's ν integrated for the PITs
            q_raw, ld_raw, st = raw_grid_terms(parts, a)  # (N, G), (N, G), (N, G, E)
            q, ld = integrate_stats(q_raw, ld_raw, st, parts.nuisance.variances)
        else:
            q, ld = (t.T for t in parts.terms(a))  # (N, G): the step's ν integrated (emissions, PITs)
    dof = torch.as_tensor(parts.dof, dtype=_F64).expand(N)
    B, T = len(seqs), max(len(s) for s in seqs)
    idx = torch.zeros(B, T, dtype=torch.long)
    mask = torch.zeros(B, T, dtype=torch.bool)
    gaps = torch.ones(B, T, dtype=torch.long)
    t_end = np.asarray(wins.t_end, np.float64)
    for b, s in enumerate(seqs):
        idx[b, : len(s)] = torch.as_tensor(np.array(s, np.int64))
        mask[b, : len(s)] = True
        if len(s) > 1:
            gaps[b, 1 : len(s)] = torch.as_tensor(
                np.maximum(np.rint(np.diff(t_end[s]) / wins.dt), 1).astype(np.int64)
            )
    if (tau is None or tau > 0) and bool((gaps[mask] != 1).any()):
        raise ValueError("track: update='hmm' with tau > 0 (or learned) needs stride-1 windows without gaps")
    if tau is not None and not (math.isfinite(float(tau)) and float(tau) >= 0):
        raise ValueError(f"track: tau must be ≥ 0 [rad/step] or None (learned), found {tau!r}")
    Q, L, D = q[idx], ld[idx], dof[idx]
    rat = getattr(lik, "rationality", None)
    engine = None
    if shared:
        rows_of = [idx[b, : len(s)] for b, s in enumerate(seqs)]  # each track's window indices
        segs = [segment_terms(q_raw[r], ld_raw[r], st[r], dof[r], parts.nuisance.variances) for r in rows_of]
        pilot = 0.01 if rho is None else float(rho)
        engine = RegimeEngine(segs, grid.log_prior, gaps, T, rat, n_beta=min(int(n_beta), 24), pilot_rho=pilot,
                              stats=[st[r] for r in rows_of], variances=parts.nuisance.variances)

    def pit_beta_one(smoothed):  # β = 1: Σ_g p(α_t = g) F_χ²(d)(−2 Q(g))
        f = torch.nan_to_num(chi2_cdf(-2.0 * Q.clamp(max=0.0), D[..., None]), nan=0.0)
        return (smoothed * f).sum(-1)

    emission_cache: dict = {}  # β-node emissions: the same for every ρ (and τ) tried below

    def run(r, smooth, t=None, pit=False):
        if engine is not None:  # regimes: segment weights, turned into marginals once (engine.finish)
            return engine(r, smooth)
        k = HMMKernel(grid, r, tau_v if t is None else t)
        if rat is None:
            p = forward_backward(Q + 0.5 * L - 0.5 * D[..., None] * _LOG2PI, k, mask, gaps, smooth=smooth)
            out = {"filtered": p.filtered, "smoothed": p.smoothed, "loglik": p.loglik,
                   "cum_loglik": p.log_norm.cumsum(-1)}
            if pit and smooth:
                out["pit"] = pit_beta_one(p.smoothed)
            return out
        return beta_forward_backward(Q, L, D, k, rat, mask, gaps, n_beta=n_beta, smooth=smooth, pit=pit,
                                     cache=emission_cache)

    if rho_prior is not None and not isinstance(rho_prior, SwitchPrior):
        raise ValueError(f"track: rho_prior must be a SwitchPrior or None (maximum likelihood), found {rho_prior!r}")
    if rho is not None:
        rho_prior = None  # ρ given: nothing to learn
    log_prior = None
    if rho_prior is not None:
        dt = float(wins.dt)
        log_prior = lambda r: rho_prior.log_density(r, dt)  # noqa: E731
    fit = None
    integ = None
    tau_v = None if tau is None else float(tau)
    if tau is None:
        if rho is not None:
            raise ValueError("track: learning tau (tau=None) needs rho=None too (they are fitted jointly)")
        pen = (lambda r: 0.0) if log_prior is None else (lambda r: float(log_prior(np.array([r]))[0]))
        with torch.no_grad():
            fit = fit_rho_tau(lambda r, t: float(run(r, False, t)["loglik"].sum()) + pen(r), rho_bounds=rho_bounds)
        rho_v, tau_v = fit["rho"], fit["tau"]
    elif rho is None and log_prior is None:
        with torch.no_grad():
            fit = fit_rho(lambda r: float(run(r, False)["loglik"].sum()), bounds=rho_bounds)
        rho_v = fit["rho"]
    elif rho is not None:
        rho_v = float(rho)
        if not 0.0 <= rho_v <= 1.0:
            raise ValueError(f"track: rho must lie in [0, 1], found {rho!r}")
    if log_prior is not None:
        with torch.no_grad():
            # β = 1: the PIT is linear in the smoothed marginal, taken once from the mixture
            integ = integrate_rho(lambda r, sm, pt: run(r, sm, pit=pt and rat is not None), log_prior,
                                  rho_bounds, prob=hdi_prob)
            if engine is not None:
                integ.update(engine.finish(integ, Q, D))
            elif rat is None:
                integ["pit"] = pit_beta_one(integ["smoothed"])
        res = integ
        rho_v = integ["rho"]
        fit = {"at_bound": integ["at_bound"], **({} if fit is None else {"profile": fit["profile"]})}
    else:
        with torch.no_grad():
            res = run(rho_v, True, pit=True)
            if engine is not None:
                res = engine.finish(res, Q, D)
    rows = idx[mask]  # window index of each (track, step)
    filt = res["filtered"][mask].numpy()
    smooth = res["smoothed"][mask].numpy()
    order = np.argsort(rows.numpy())
    filt, smooth = filt[order], smooth[order]  # window order
    track_of = torch.arange(B)[:, None].expand(B, T)[mask].numpy()[order]
    step_of = torch.arange(T)[None, :].expand(B, T)[mask].numpy()[order]
    ss = summarise_marginals(smooth, grid, hdi_prob, mode_share)
    fs = summarise_marginals(filt, grid, hdi_prob, mode_share)
    tab = _meta(wins)
    tab["step"] = step_of
    # the scored (first) action of a window is at its first frame
    tab["t_action"] = t_end - (int(wins.actions.shape[1])) * float(wins.dt)
    for k in ("mean", "sd", "hdi_low", "hdi_high"):
        tab[k] = ss[k]
    tab["mean_deg"] = np.degrees(ss["mean"])
    tab["sd_deg"] = np.degrees(ss["sd"])
    tab["hdi_low_deg"], tab["hdi_high_deg"] = np.degrees(ss["hdi_low"]), np.degrees(ss["hdi_high"])
    tab["r_hat"] = np.nan  # exact quadrature: no chains
    tab["ess_bulk"] = tab["ess_tail"] = np.nan
    tab["divergences"] = 0
    tab["map"] = ss["map"]
    tab["hdi_set"] = ss["hdi_set"]
    tab["hdi_n"] = ss["hdi_n"]
    tab["n_modes"] = ss["n_modes"]
    tab["modes"] = ss["modes"]
    for k in ("mean", "sd", "map", "hdi_low", "hdi_high", "hdi_set", "n_modes", "modes"):
        tab[f"filt_{k}"] = fs[k]
    ll = res["loglik"].numpy()
    tab["track_loglik"] = ll[track_of]
    # posterior predictive PIT of each step's action under its smoothed (α_t, β) law
    pit = res["pit"][mask].numpy()[order]
    pit = np.where(dof.numpy() > 0, pit, np.nan)  # nothing scored (censored): no check
    tab["pit"], tab["misfit"] = pit, misfit(pit)
    if rat is not None:
        tab["beta_mean"] = res["beta_mean"].numpy()[track_of]
        tab["beta_sd"] = res["beta_sd"].numpy()[track_of]
    if engine is not None:  # the regime's taste offsets beside α (absolute: the windows' assumed value + ν)
        off = parts.nuisance.offset.numpy()
        mu, sd = res["tastes_mean"][mask].numpy()[order], res["tastes_sd"][mask].numpy()[order]
        for i, name in enumerate(parts.nuisance.names):
            tab[f"{name}_mean"], tab[f"{name}_sd"] = off[:, i] + mu[:, i], sd[:, i]
    tab["rho"] = rho_v
    if integ is not None:
        tab["rho_low"], tab["rho_high"] = integ["rho_low"], integ["rho_high"]
    tab["tau"] = tau_v
    tab["prior_loc"], tab["prior_scale"] = float(prior.loc), float(prior.scale)
    tab["prior_clamped"] = False
    tab["sampler"] = "hmm-grid"
    tab["_row"] = np.arange(N)
    w = grid.weights.numpy()
    marg = {
        "grid": grid.points.numpy(),
        "weights": w,
        "filtered": filt / w,
        "smoothed": smooth / w,
        "smoothed_modes": ss["mode_points"],
        "smoothed_mode_masses": ss["mode_masses"],
        "filtered_modes": fs["mode_points"],
        "filtered_mode_masses": fs["mode_masses"],
    }
    attrs = {
        "tastes": None if parts.nuisance is None else tastes,
        "rho": rho_v,
        "tau": tau_v,
        "rho_learned": rho is None,
        "tau_learned": tau is None,
        "tau_profile": None if tau is not None else fit["profile"],
        "rho_at_bound": None if fit is None else fit["at_bound"],
        "rho_bounds": tuple(rho_bounds),
        "loglik": {
            f"{tab['recording'][s[0]]}/{tab['vehicle_id'][s[0]]}": float(ll[b])
            for b, s in enumerate(seqs)
        },
        "loglik_total": float(ll.sum()) if integ is None else integ["loglik_total"],
        "grid_size": G,
        "mode_share": float(mode_share),
        "rationality": None if rat is None else rat.to_dict(),
        "rho_method": ("fit_rho_tau: fit_rho per tau on TAU_CANDIDATES, then bounded search on log tau"
                       if tau is None else "scipy.optimize.minimize_scalar(bounded) on logit rho")
        if rho is None
        else "given",
    }
    if integ is not None:
        attrs.update(
            rho_low=integ["rho_low"], rho_high=integ["rho_high"], rho_mean=integ["rho_mean"],
            rho_interval_prob=float(hdi_prob),
            rho_posterior={"rho": integ["rho_nodes"].tolist(), "mass": integ["rho_weights"].tolist()},
            rho_prior=rho_prior.to_dict(float(wins.dt)),
            rho_method=("integrated: posterior on a two-stage logit-rho grid (svo_infer.temporal.hmm.prior."
                        "integrate_rho); rho = posterior median" + ("; tau by fit_rho_tau on log likelihood + "
                                                                   "log prior of rho" if tau is None else "")),
        )
    else:
        attrs["rho_prior"] = None
    gen = torch.Generator().manual_seed(int(seed))
    pts = grid.points[None].expand(N, G)
    draws = grid_draws(pts, torch.as_tensor(smooth / w), 2 * int(n_draws), gen).numpy()
    draws = draws.T.reshape(2, int(n_draws), N)
    # what the data cannot tell: the sign of α where a window's likelihood is symmetric in α → −α
    tab["sign_unidentified"] = sign_unidentified(lik)
    for k, v in folded_summary(draws, hdi_prob).items():
        tab[k] = v
    post = Posterior(
        draws,
        _meta(wins),
        {},
        None,
        {
            "loc": np.full(N, float(prior.loc)),
            "scale": np.full(N, float(prior.scale)),
            "low": np.full(N, float(prior.low)),
            "high": np.full(N, float(prior.high)),
        },
        "hmm",
        (ss["mean"], ss["sd"]),
        {},
        {"update": "hmm"},
        grid=(pts.numpy(), smooth / w),
    )
    post.extra.update({k: np.asarray(tab[k]) for k in ("pit", "misfit", "sign_unidentified")})
    return pd.DataFrame(tab), marg, attrs, post
