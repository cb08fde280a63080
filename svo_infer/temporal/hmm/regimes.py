r"""Regimes: α and the driver's tastes constant between switches, redrawn together at a switch.

The stay/switch chain of :mod:`svo_infer.temporal.hmm` (τ = 0) is a product-partition model: a
track is cut into segments by switches (probability ρ_n between two actions n steps apart), and
each segment draws a fresh α from the prior π. ``HMM(tastes="regime")`` lets the segment draw
the driver's taste offsets ``ν = (δv, δκ)`` (:mod:`svo_infer.model.likelihood.nuisance`) with
it, ``ν ~ N(0, Σ/β)``: within a regime the steps share one ν, which then integrates in closed
form over the segment's summed statistics (the pooled rule's ``Q' = Q + ½ bᵀ(a + Σ⁻¹)⁻¹b``,
``L' = L − log|I + Σa|``, both free of β). Without a switch this is the pooled ``exact`` rule
with one ν; integrating each step's ν separately (``tastes="step"``) lets offsets average out
along the track and reads the tastes-assumed answer.

Exact recursions over change points (Fearnhead 2006), per β node (β is one per track,
integrated outside by :func:`~svo_infer.temporal.hmm.filtering.beta_forward_backward`): with
``m(s, e) = log Σ_g π_g exp(β Q'_{s..e}(g) + ½ L'_{s..e}(g)) + (D/2) log β − (D/2) log 2π`` the
segment evidence, ``c_n = log(1 − ρ_n)`` per within-segment step,

* forward ``F[0] = 0``, ``F[e+1] = logsumexp_{s ≤ e} F[s] + [s > 0] log ρ_{n_s} + Σ_{s<i≤e} c_{n_i} + m(s, e)``;
  the track's log evidence is ``F[T]`` and the step's log normaliser ``F[t+1] − F[t]``;
* backward ``R[s] = logsumexp_{e ≥ s} Σ_{s<i≤e} c_{n_i} + m(s, e) + [e < T−1](log ρ_{n_{e+1}} + R[e+1])``;
* a segment's posterior probability is the product of its forward, evidence and backward terms
  over ``F[T]``; the smoothed α_t marginal sums, over the segments that contain t, that
  probability times the segment's α posterior (``∝ π_g exp(β Q' + ½ L')``); the filtered one
  sums over the segments that end at t, weighted by the forward terms.

O(T² G) per track and β node (segments of every length); the segment evidences do not depend on
ρ and are kept across a ρ search. With no taste statistics (``a = b = 0``) the recursions equal
the stay/switch forward–backward exactly (tested).
"""

from __future__ import annotations

import math

import torch

from svo_infer.model.likelihood.interpolant import evaluate_many
from svo_infer.model.likelihood.nuisance import _conditional

__all__ = ["raw_grid_terms", "segment_terms", "segment_evidence", "regime_posterior", "segment_marginals",
           "segment_tastes", "RegimeEngine"]

_F64 = torch.float64
_LOG2PI = math.log(2 * math.pi)
_NEG = -math.inf


def raw_grid_terms(parts, alpha: torch.Tensor):
    """The steps' parts before any taste integration: Q, L (N, G) (ν = 0, support-masked) and
    the packed taste statistics (N, G, E) (zero where a window integrated its own ν: a
    restricted support) of ``parts`` at alpha (G, N) [rad]."""
    vals = evaluate_many([parts.data, parts.logdet] + parts.nuisance.stats, alpha)  # (G, N, 2 + E)
    q, ld = vals[..., 0], vals[..., 1]
    if parts.data.support is not None:
        q, ld = parts.data._mask(alpha, q), parts.logdet._mask(alpha, ld)
    return q.T.contiguous(), ld.T.contiguous(), vals[..., 2:].transpose(0, 1).contiguous()


def segment_terms(Q, L, stats, dof, variances):
    """The taste-integrated parts of every segment ``s..e`` of one track.

    Q, L : (T, G) raw data term and log-determinant per step (−inf outside a support).
    stats : (T, G, E) packed taste statistics (:func:`~svo_infer.model.likelihood.nuisance.nuisance_terms`).
    dof : (T,) scored entries.
    variances : (m,) diag(Σ) per unit β.

    Returns Qp, Lp (T, T, G) (entry [s, e]; −inf where e < s or a step is outside the support)
    and D (T, T) the scored entries.
    """
    T, G = Q.shape
    bad = ~torch.isfinite(Q) | ~torch.isfinite(L)

    def prefix(x):  # c[j] = Σ_{i < j} x_i, (T + 1, ...)
        return torch.cat([torch.zeros(1, *x.shape[1:], dtype=_F64), torch.cumsum(x, 0)], 0)

    cq = prefix(torch.where(bad, torch.zeros_like(Q), Q))
    cl = prefix(torch.where(bad, torch.zeros_like(L), L))
    cb = prefix(bad.to(_F64))
    cs = prefix(stats)
    cd = prefix(dof.to(_F64))
    Qp = torch.full((T, T, G), _NEG, dtype=_F64)
    Lp = torch.zeros(T, T, G, dtype=_F64)
    rows = max(1, _CHUNK // max(T * G * max(stats.shape[-1], 1), 1))
    for r0 in range(0, T, rows):  # segments starting at s = r0 … r0 + rows − 1: [s, e] = c[e + 1] − c[s]
        sl = slice(r0, min(r0 + rows, T))
        b, _, Vb, logdet = _conditional(cs[1:][None] - cs[sl][:, None], variances)
        q = cq[1:][None] - cq[sl][:, None] + 0.5 * (b * Vb).sum(-1)
        ok = (torch.arange(T)[None, :] >= torch.arange(T)[sl, None])[..., None] & (cb[1:][None] - cb[sl][:, None] < 0.5)
        Qp[sl] = torch.where(ok, q, torch.full_like(q, _NEG))
        Lp[sl] = torch.where(ok, cl[1:][None] - cl[sl][:, None] - logdet, torch.zeros_like(q))
    D = cd[1:][None] - cd[:-1][:, None]
    return Qp, Lp, D


_CHUNK = 20_000_000  # numbers of one (k, T, T, G) block


def _chunks(K: int, T: int, G: int):
    step = max(1, _CHUNK // max(T * T * G, 1))
    return [slice(i, min(i + step, K)) for i in range(0, K, step)]


def _alpha_terms(Qp, Lp, log_pi, beta):
    """log π_g + β Q'(s, e, g) + ½ L'(s, e, g) (k, T, T, G) for β nodes (k,)."""
    return log_pi + beta[:, None, None, None] * Qp[None] + 0.5 * Lp[None]


def segment_evidence(Qp, Lp, D, log_pi, beta):
    """m (K, T, T): each segment's log evidence at β nodes (K,) (−inf where e < s)."""
    K, (T, _, G) = len(beta), Qp.shape
    m = torch.empty(K, T, T, dtype=_F64)
    for sl in _chunks(K, T, G):
        m[sl] = torch.logsumexp(_alpha_terms(Qp, Lp, log_pi, beta[sl]), -1)
    return m + 0.5 * D[None] * (torch.log(beta)[:, None, None] - _LOG2PI)


def regime_posterior(m, rho, gaps, smooth: bool = True):
    """The change-point recursions of the module docstring for one track and K β nodes.

    m : (K, T, T) :func:`segment_evidence`; rho : switch probability per step; gaps : (T,) steps
    between action t − 1 and t (entry 0 unused).

    Returns dict ``loglik`` (K,) [nats], ``log_norm`` (K, T) ``log p(a_t | a_{<t})``, and with
    ``smooth`` ``segments`` (K, T, T) the posterior probability of each segment [s, e] and
    ``ending`` (K, T, T) the filtering weight of the segment [s, t] given the actions up to t.
    """
    K, T, _ = m.shape
    rho = float(rho)
    n = gaps.to(_F64)
    stay = n * math.log1p(-rho) if rho < 1 else torch.full_like(n, _NEG)  # log(1 − ρ_n)
    sw = torch.log(-torch.expm1(stay)) if rho > 0 else torch.full_like(n, _NEG)  # log ρ_n
    stay = stay.clone()
    stay[0] = 0.0
    cw = torch.cumsum(stay, 0)  # cw[j] = Σ_{1 ≤ i ≤ j} log(1 − ρ_{n_i})
    within = cw[None, :] - cw[:, None]  # [s, e]: Σ_{s < i ≤ e}
    enter = sw.clone()
    enter[0] = 0.0  # the first segment starts with the track
    F = torch.full((K, T + 1), _NEG, dtype=_F64)
    F[:, 0] = 0.0
    for e in range(T):
        F[:, e + 1] = torch.logsumexp(F[:, : e + 1] + enter[: e + 1] + within[: e + 1, e] + m[:, : e + 1, e], -1)
    loglik = F[:, T]
    out = {"loglik": loglik, "log_norm": F[:, 1:] - F[:, :-1]}
    if not smooth:
        return out
    R = torch.full((K, T + 1), _NEG, dtype=_F64)  # R[T] unused
    tail = torch.full((K, T), _NEG, dtype=_F64)  # tail[e] = log ρ_{n_{e+1}} + R[e+1] (0 at the end)
    tail[:, T - 1] = 0.0
    for s in range(T - 1, -1, -1):
        R[:, s] = torch.logsumexp(within[s, s:] + m[:, s, s:] + tail[:, s:], -1)
        if s > 0:
            tail[:, s - 1] = sw[s] + R[:, s]
    reach = (F[:, :T] + enter)[:, :, None] + within[None] + m  # (K, s, e): forward mass of [s, e]
    out["segments"] = torch.exp(reach + tail[:, None, :] - loglik[:, None, None])
    out["ending"] = torch.exp(reach - F[:, None, 1:])
    return out


def segment_marginals(Qp, Lp, log_pi, beta, segments, ending):
    """α_t's smoothed and filtered masses (K, T, G) at β nodes (K,) from the segment weights
    (K, T, T) of :func:`regime_posterior` (or their mixtures over ρ, to which these are linear)."""
    K, (T, _, G) = len(beta), Qp.shape
    low = torch.triu(torch.ones(T, T, dtype=_F64))  # [s, t] = 1 where s ≤ t
    smoothed = torch.empty(K, T, G, dtype=_F64)
    filtered = torch.empty(K, T, G, dtype=_F64)
    for sl in _chunks(K, T, G):
        post = torch.nan_to_num(torch.softmax(_alpha_terms(Qp, Lp, log_pi, beta[sl]), -1), nan=0.0)  # (k, s, e, G)
        x = segments[sl, ..., None] * post
        # smoothed[t] = Σ_{s ≤ t} Σ_{e ≥ t} x[s, e] = Σ_{s ≤ t} (Σ_e x[s, e] − Σ_{e < t} x[s, e])
        before = torch.cumsum(x, 2) - x  # [s, t] = Σ_{e < t}
        smoothed[sl] = ((x.sum(2, keepdim=True) - before) * low[None, :, :, None]).sum(1)
        filtered[sl] = (ending[sl, ..., None] * post).sum(1)
    return smoothed, filtered


def segment_tastes(stats, Qp, Lp, log_pi, beta, segments, variances):
    """The taste offsets' smoothed posterior mean and sd at each step, (T, m) each: ν given a
    segment, α and β is ``N(V b, V/β)`` (``V = (a + Σ⁻¹)⁻¹``, b, a the segment's summed statistics),
    mixed over the segments containing t, α and the β nodes with the weights of
    :func:`segment_marginals` (``segments`` (K, T, T) already carries the β weights).

    stats : (T, G, E) the track's packed taste statistics; Qp, Lp : :func:`segment_terms`;
    beta : (K,) β nodes; variances : (m,) diag(Σ)."""
    T, G, _ = stats.shape
    m = len(variances)
    cs = torch.cat([torch.zeros(1, G, stats.shape[-1], dtype=_F64), torch.cumsum(stats, 0)], 0)
    first = torch.zeros(T, m, dtype=_F64)
    second = torch.zeros(T, m, dtype=_F64)
    mass = torch.zeros(T, dtype=_F64)
    rows = max(1, _CHUNK // max(T * G * max(stats.shape[-1], 1) * len(beta), 1))
    cover = torch.triu(torch.ones(T, T, dtype=_F64))  # [s, t] = 1 where s ≤ t
    for r0 in range(0, T, rows):
        sl = slice(r0, min(r0 + rows, T))
        _, V, Vb, _ = _conditional(cs[1:][None] - cs[sl][:, None], variances)  # (r, T, G, m[, m])
        valid = (torch.arange(T)[None, :] >= torch.arange(T)[sl, None])[..., None, None]  # e ≥ s
        Vb = torch.where(valid, Vb, torch.zeros_like(Vb))
        vdiag = torch.where(valid, torch.diagonal(V, dim1=-2, dim2=-1), torch.zeros_like(Vb))
        la = log_pi + beta[:, None, None, None] * Qp[sl][None] + 0.5 * Lp[sl][None]  # (K, r, T, G)
        w = segments[:, sl, :, None] * torch.nan_to_num(torch.softmax(la, -1), nan=0.0)  # (K, r, e, G)
        y1 = torch.einsum("kreg,regi->krei", w, Vb).sum(0)  # (r, e, m)
        y2 = (torch.einsum("kreg,regi->krei", w, Vb**2)
              + torch.einsum("kreg,k,regi->krei", w, 1.0 / beta, vdiag)).sum(0)
        y0 = w.sum((0, 3))  # (r, e)
        for y, acc in ((y1, first), (y2, second), (y0[..., None], None)):
            # Σ over segments [s, e] ∋ t: Σ_{s ≤ t} Σ_{e ≥ t} y[s, e]
            suffix = torch.flip(torch.cumsum(torch.flip(y, [1]), 1), [1])  # [s, t] = Σ_{e ≥ t}
            tot = (suffix * cover[sl][..., None]).sum(0)
            if acc is None:
                mass += tot[..., 0]
            else:
                acc += tot
    mean = first / mass[:, None]
    return mean, (second / mass[:, None] - mean**2).clamp(min=0).sqrt()


class RegimeEngine:
    """Regimes for B tracks (padded to T steps) with β integrated outside on fixed nodes.

    segs : list of :func:`segment_terms` per track; log_pi : (G,) grid log prior masses;
    gaps : (B, T); rationality : RationalityPrior or None (β = 1); n_beta : β nodes; stats,
    variances : the tracks' packed taste statistics (list of (T_b, G, E)) and diag(Σ), for the
    offsets' moments (``tastes_mean, tastes_sd`` of :meth:`finish`; optional); pilot_rho :
    the ρ at which each track's β nodes are placed (the two-stage rule of
    :func:`~svo_infer.temporal.hmm.filtering.beta_forward_backward`: stage 1 over the prior's
    1e-6 … 1 − 1e-6 quantiles, stage 2 on the region within 30 nats of its maximum). The nodes
    stay fixed for every ρ, so the segment evidences are computed once and the per-ρ outputs mix
    linearly (:meth:`__call__` returns segment weights; :meth:`finish` turns their mixture over
    ρ into α marginals and PITs, once).
    """

    def __init__(self, segs, log_pi, gaps, T: int, rationality, n_beta: int = 24, pilot_rho: float = 0.01,
                 stats=None, variances=None):
        from svo_infer.temporal.hmm.filtering import beta_prior_nodes, beta_stage2_nodes

        self.segs, self.log_pi, self.gaps, self.T = segs, log_pi, gaps, int(T)
        self.stats, self.variances = stats, variances  # per track (T_b, G, E), for the tastes' moments
        B = len(segs)
        if rationality is None:
            self.u = torch.zeros(B, 1, dtype=_F64)
            self.base = torch.zeros(B, 1, dtype=_F64)
            self.evidence = [segment_evidence(*sg, log_pi, torch.ones(1, dtype=_F64)) for sg in segs]
            return
        log_prior_u, u1 = beta_prior_nodes(rationality, B, int(n_beta))
        lp1 = torch.stack([regime_posterior(segment_evidence(*sg, log_pi, torch.exp(u1[b])), pilot_rho,
                                            gaps[b, : sg[0].shape[0]], smooth=False)["loglik"]
                           for b, sg in enumerate(segs)]) + log_prior_u(u1)
        self.u, lw = beta_stage2_nodes(u1, lp1, int(n_beta))
        self.base = lw + log_prior_u(self.u)  # (B, K) prior quadrature weights in log β
        self.evidence = [segment_evidence(*sg, log_pi, torch.exp(self.u[b])) for b, sg in enumerate(segs)]

    def __call__(self, rho, smooth: bool) -> dict:
        """Per track at ρ: ``loglik`` (B,), ``cum_loglik`` (B, T), ``beta_mean, beta_sd`` (B,),
        and with ``smooth`` the β-weighted segment weights ``smoothed`` (B, K, T, T) and
        ``filtered`` (B, T, K·T) (linear stand-ins for the α marginals, see :meth:`finish`)."""
        B, K, T = len(self.segs), self.u.shape[1], self.T
        ll = torch.zeros(B, dtype=_F64)
        cum = torch.zeros(B, T, dtype=_F64)
        out = {}
        if smooth:
            seg_w = torch.zeros(B, K, T, T, dtype=_F64)
            end_w = torch.zeros(B, T, K, T, dtype=_F64)
        bm = torch.zeros(B, dtype=_F64)
        bsd = torch.zeros(B, dtype=_F64)
        beta = torch.exp(self.u)
        for b, m in enumerate(self.evidence):
            Tb = m.shape[1]
            r = regime_posterior(m, rho, self.gaps[b, :Tb], smooth)
            logw = self.base[b] + r["loglik"]
            ll[b] = torch.logsumexp(logw, -1)
            w = torch.softmax(logw, -1)
            c = self.base[b][:, None] + torch.cumsum(r["log_norm"], -1)  # (K, Tb)
            cum[b, :Tb] = torch.logsumexp(c, 0)
            cum[b, Tb:] = cum[b, Tb - 1]
            bm[b] = (w * beta[b]).sum()
            bsd[b] = ((w * (beta[b] - bm[b]) ** 2).sum()).clamp(min=0).sqrt()
            if smooth:
                seg_w[b, :, :Tb, :Tb] = w[:, None, None] * r["segments"]
                wt = torch.softmax(c, 0)  # (K, Tb) β given the actions up to t
                end_w[b, :Tb, :, :Tb] = (wt[:, None, :] * r["ending"]).permute(2, 0, 1)
        out.update(loglik=ll, cum_loglik=cum, beta_mean=bm, beta_sd=bsd)
        if smooth:
            out.update(smoothed=seg_w, filtered=end_w.reshape(B, T, K * T))
        return out

    def finish(self, res: dict, Q, dof, pit: bool = True) -> dict:
        """Replace the stand-ins of ``res`` (:meth:`__call__`, or its mixture over ρ) by the α
        marginals (B, T, G) and add ``pit`` (B, T): each step's action under the smoothed law of
        (α_t, β), with that step's ν integrated under its prior (Q (B, T, G), dof (B, T): the
        step's Q' and scored entries), and, with ``stats``, ``tastes_mean, tastes_sd`` (B, T, m)
        the offsets' smoothed moments (:func:`segment_tastes`)."""
        from svo_infer.infer.checks import chi2_cdf

        B, K, T = len(self.segs), self.u.shape[1], self.T
        G = len(self.log_pi)
        seg_w, end_w = res["smoothed"], res["filtered"].reshape(B, T, K, T).permute(0, 2, 3, 1)  # (B, K, s, t)
        smoothed = torch.zeros(B, T, G, dtype=_F64)
        filtered = torch.zeros(B, T, G, dtype=_F64)
        smoothed[:] = filtered[:] = torch.exp(self.log_pi)  # padded steps
        pits = torch.zeros(B, T, dtype=_F64)
        m = 0 if self.stats is None else len(self.variances)
        nu_mean = torch.full((B, T, m), math.nan, dtype=_F64)
        nu_sd = torch.full((B, T, m), math.nan, dtype=_F64)
        beta = torch.exp(self.u)
        for b, (Qp, Lp, _) in enumerate(self.segs):
            Tb = Qp.shape[0]
            used = torch.nonzero(seg_w[b].sum((1, 2)) > 1e-12)[:, 0]
            sm, fl = segment_marginals(Qp, Lp, self.log_pi, beta[b, used], seg_w[b, used][:, :Tb, :Tb],
                                       end_w[b, used][:, :Tb, :Tb])
            smoothed[b, :Tb] = sm.sum(0)
            filtered[b, :Tb] = fl.sum(0)
            if pit:
                f = torch.nan_to_num(chi2_cdf(-2.0 * beta[b, used, None, None] * Q[b, :Tb].clamp(max=0.0)[None],
                                              dof[b, :Tb][None, :, None]), nan=0.0)
                pits[b, :Tb] = (sm * f).sum((0, 2))
            if m:
                nu_mean[b, :Tb], nu_sd[b, :Tb] = segment_tastes(self.stats[b], Qp, Lp, self.log_pi, beta[b, used],
                                                                seg_w[b, used][:, :Tb, :Tb], self.variances)
        out = dict(res)
        if m:
            out["tastes_mean"], out["tastes_sd"] = nu_mean, nu_sd
        out["smoothed"] = smoothed / smoothed.sum(-1, keepdim=True)
        out["filtered"] = filtered / filtered.sum(-1, keepdim=True)
        if pit:
            out["pit"] = pits
        return out
