"""Damped Newton for the optimum u*(α) of many (α, window) elements (the optimum Laplace expansion)."""

from __future__ import annotations

import torch

from svo_infer.model.likelihood.linalg import _chol_solve, _floored_step
from svo_infer.model.reward import RewardDerivatives, RewardModel

_OPT_BLOCK = 2048  # (α, window) elements per block of the optimum expansion's Newton solve
_NEWTON_TOL = 1e-6  # [m/s²] Newton stops once every entry of its step is below this


class _OptimumSolver:
    """Damped Newton for ``u*(α) = argmax_u R_α(u)`` of many (α, window) elements at once.

    ``R_α = R_q + R_nl``: the quadratic features (``Feature.quadratic``) are an exact
    second-order expansion about the demonstration from the derivatives a window already has
    (value, gradient and Hessian of each group), so a Newton step re-evaluates only the
    non-quadratic features (:meth:`RewardModel.combined_at` over their few local components;
    no per-feature Hessian is formed, one matrix product maps the local Hessians of a whole
    block to u). The first step uses the demonstration's group derivatives (no evaluation).
    Steps solve ``(−H) s = g`` over the scored entries by Cholesky (the eigenvalue floor only
    where −H is not positive definite) with backtracking on R (the largest of 1, ½, …, 2⁻⁸ that
    does not lower it); an element stops when every entry of its step is below
    :data:`_NEWTON_TOL` — that step is taken, and −H and its Cholesky factor are those of the
    point it starts from (an O(1e-6) relative difference: node values move by < 1e-6 nats, 10³
    below the interpolation tolerance; 1e-9 took 25 % more evaluations for 1e-7 nats) —
    or after ``steps`` iterations.
    """

    def __init__(self, windows, reward: RewardModel, derivs: RewardDerivatives, theta, entries, groups,
                 step_weights, steps: int):
        self.reward, self.entries, self.steps = reward, entries, int(steps)
        self.u_demo = windows.flat_actions()
        self.ctx = reward.context(windows, self.u_demo.dtype)
        self.c, self.M = reward.local_map(windows)
        T = self.M.shape[0]
        disc = reward.step_discount(T, self.u_demo.dtype, step_weights)
        self.disc = disc.expand(len(windows), T) if disc.dim() == 1 else disc
        quad = torch.tensor([f.quadratic for f in reward.features])
        self.nonlinear = torch.nonzero(~quad)[:, 0].tolist()
        self.groups_of = torch.tensor([f.group for f in reward.features])
        self.theta = theta
        _, qg, qh = derivs.groups(theta * quad.to(theta.dtype))  # the quadratic part about the demo
        self.qg = qg
        self.nl_value = derivs.value[:, self.nonlinear]  # (N, F_nl) the non-quadratic features at the demo
        d = qh.shape[-1]
        self.qh_shared = bool((qh == qh[:1]).all())  # no step weights: one Hessian for every window
        self.qh = qh[0].reshape(3, d * d) if self.qh_shared else qh.reshape(len(windows), 3, d * d)
        self.d = d
        _, self.demo_grad, demo_hess = groups  # at the demo, on the scored entries
        k = demo_hess.shape[-1]
        self.demo_hess = demo_hess.reshape(len(windows), 3, k * k)
        # neighbour slots used per window (present slots come first): blocks are trimmed to their maximum
        present = self.ctx.mask.amax(1) > 0  # (N, K)
        K = present.shape[-1]
        self.slots = torch.where(present, torch.arange(1, K + 1), torch.zeros((), dtype=torch.long)).amax(-1)

    def _nl(self, u, nidx, fw, ctx, derivatives=True):
        return self.reward.combined_at(ctx, self.c[nidx], self.M, u, fw, self.disc[nidx], self.nonlinear,
                                       derivatives)

    def solve(self, alpha: torch.Tensor, win: torch.Tensor) -> dict:
        """Newton from the demonstration for the elements (window ``win[i]``, angle ``alpha[i, j]``):
        alpha (Nb, P) [rad], win (Nb,) window indices; elements are flattened window-major
        (element ``i·P + j``).

        Returns a dict of per-element tensors: ``u`` (B, d) the optimum; ``q`` (B,) =
        R(u_demo) − R(u*) ≤ 0; ``A`` (B, k, k) = −H(u*) on the k scored entries; ``L`` (B, k, k)
        its Cholesky factor (identity where it is not positive definite; ``chol_ok`` (B,) where
        the factorisation succeeded); ``pd`` (B,) −H(u*)
        positive definite, Newton converged and the quadratic part of −H positive definite (R_α
        bounded above, so that the law exists); ``converged`` (B,).
        """
        e = self.entries
        Nb, P = alpha.shape
        B = Nb * P
        k = len(e)
        nidx = win.repeat_interleave(P)
        coef3 = torch.stack([torch.ones_like(alpha), torch.cos(alpha), torch.sin(alpha)], -1)  # (Nb, P, 3)
        coef = coef3.reshape(B, 3)
        fw = self.theta[None, :] * coef[:, self.groups_of]  # (B, F)
        ud = self.u_demo[nidx]
        gq0 = torch.bmm(coef3, self.qg[win]).reshape(B, -1)  # ∇R_q at the demo
        if self.qh_shared:  # −∇²R_q (constant)
            Aq = -(coef @ self.qh).reshape(B, self.d, self.d)
        else:
            Aq = -torch.bmm(coef3, self.qh[win]).reshape(B, self.d, self.d)
        kmax = int(self.slots[nidx].max()) if B else 0  # neighbour slots any of these windows uses
        ctx = self.ctx.take(nidx, kmax)

        def rq(s, Aq_, gq_):  # R_q(demo + s) − R_q(demo), exact
            return (gq_ * s).sum(-1) - 0.5 * (s * (Aq_ @ s[..., None])[..., 0]).sum(-1)

        rnl_demo = (fw[:, self.nonlinear] * self.nl_value[nidx]).sum(-1)
        full = k == self.d
        # the active elements' state, compacted as elements converge: index, u, R(u), and −H, ∇R
        # on the scored entries at u; converged elements are written to the outputs
        act = torch.arange(B)
        u_a, r_a = ud.clone(), rnl_demo.clone()
        A_a = -torch.bmm(coef3, self.demo_hess[win]).reshape(B, k, k)
        g_a = torch.bmm(coef3, self.demo_grad[win]).reshape(B, k)
        ud_a, Aq_a, gq_a, fw_a, n_a, ctx_a = ud, Aq, gq0, fw, nidx, ctx
        u_out, r_out = ud.clone(), rnl_demo.clone()
        A_out = torch.empty(B, k, k, dtype=ud.dtype)
        L_out = torch.empty(B, k, k, dtype=ud.dtype)
        pd = torch.zeros(B, dtype=torch.bool)
        converged = torch.zeros(B, dtype=torch.bool)
        for it in range(self.steps + 1):
            L, info = torch.linalg.cholesky_ex(A_a)
            ok = info == 0
            step_e = _chol_solve(L, g_a)
            if not bool(ok.all()):
                step_e[~ok] = _floored_step(A_a[~ok], g_a[~ok])
            moving = step_e.abs().max(-1).values >= _NEWTON_TOL
            if it == self.steps:  # out of iterations: report where it stands, not converged
                moving = torch.zeros_like(moving)
            else:
                # converged: the last step (< _NEWTON_TOL) is taken, −H is kept from where it was
                # just evaluated and factorised (R changes by O(step²), −H by O(step))
                stop = ~moving
                converged[act[stop]] = True
                if full:
                    u_a[stop] += step_e[stop]
                else:
                    u_a[stop.nonzero()[:, 0][:, None], e[None, :]] += step_e[stop]
            if not bool(moving.all()):
                stop = ~moving
                done = act[stop]
                u_out[done], r_out[done], A_out[done], L_out[done] = u_a[stop], r_a[stop], A_a[stop], L[stop]
                pd[done] = ok[stop]
                act, step_e = act[moving], step_e[moving]
                if len(act) == 0:
                    break
                u_a, r_a, ud_a, Aq_a, gq_a = u_a[moving], r_a[moving], ud_a[moving], Aq_a[moving], gq_a[moving]
                fw_a, n_a, ctx_a = fw_a[moving], n_a[moving], ctx_a.take(moving)
            if full:
                step = step_e
            else:
                step = torch.zeros_like(u_a)
                step[:, e] = step_e
            uc = u_a + step
            vc, gc, Hc = self._nl(uc, n_a, fw_a, ctx_a)
            r_c = rq(uc - ud_a, Aq_a, gq_a) + vc
            worse = torch.nonzero(r_c < r_a - 1e-12)[:, 0]
            if len(worse):  # backtracking: the largest of ½, ¼, … (7 more halvings) that does not lower R
                t = torch.full((len(worse),), 0.5, dtype=ud.dtype)
                sub = ctx_a.take(worse)
                uw, stw, rw = u_a[worse], step[worse], r_a[worse]
                udw, Aqw, gqw, nw, fww = ud_a[worse], Aq_a[worse], gq_a[worse], n_a[worse], fw_a[worse]
                for _ls in range(7):
                    ut = uw + t[:, None] * stw
                    better = rq(ut - udw, Aqw, gqw) + self._nl(ut, nw, fww, sub, False)[0] >= rw - 1e-12
                    if better.all():
                        break
                    t = torch.where(better, t, 0.5 * t)
                ut = uw + t[:, None] * stw
                v2, g2, H2 = self._nl(ut, nw, fww, sub)
                uc[worse], vc[worse], gc[worse], Hc[worse] = ut, v2, g2, H2
                r_c[worse] = rq(ut - udw, Aqw, gqw) + v2
            u_a, r_a = uc, r_c
            A_full = Aq_a - Hc
            g_full = gq_a - (Aq_a @ (uc - ud_a)[..., None])[..., 0] + gc
            A_a = A_full if full else A_full[:, e][:, :, e]
            g_a = g_full if full else g_full[:, e]
        eye = torch.eye(k, dtype=ud.dtype)
        L_out = torch.where(pd[:, None, None], L_out, eye)
        # the law exists only where R_α is bounded above: the quadratic part (which the bounded,
        # decaying non-quadratic features cannot outweigh far from the demonstration) must be
        # concave too — else a local maximum Newton may find is not a normalisable mode
        if self.qh_shared:
            vals, inv = torch.unique(alpha.reshape(-1), return_inverse=True)
            cu = torch.stack([torch.ones_like(vals), torch.cos(vals), torch.sin(vals)], -1)
            Aqu = -(cu @ self.qh).reshape(-1, self.d, self.d)
            q_pd = (torch.linalg.cholesky_ex(Aqu[:, e][:, :, e] if not full else Aqu)[1] == 0)[inv]
        else:
            q_pd = torch.linalg.cholesky_ex(Aq[:, e][:, :, e] if not full else Aq)[1] == 0
        return {"u": u_out, "q": rnl_demo - r_out, "A": A_out, "L": L_out, "pd": pd & converged & q_pd,
                "converged": converged, "bounded": q_pd, "chol_ok": pd}
