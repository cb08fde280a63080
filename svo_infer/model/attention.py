r"""The paper's temporal self-attention encoder (Section III-B), turned into per-step reward
weights ``w_t`` for the MaxEnt-IRL likelihood.

Inputs: 4 features per frame ``τ_t``, in one of two modes (``inputs=``).

* ``"context"`` (default): what the driver faces, **without the actions being scored** —
  for the neighbour nearest to the ego's constant-velocity reference ``p_t = p_0 + v_0 t·dt``
  (the window's first state carried forward): its offsets ``Δx, Δy`` [m] and relative speed
  ``Δvx`` [m/s] at frame t, and the number of neighbours within 30 m of ``p_t``. With no
  neighbour at a frame: ``Δx = 100 m, Δy = 0, Δvx = 0``, count 0.
* ``"trajectory"`` (the paper's): the ego's own ``[x_t, y_t, v_t, a_t]`` (position [m], speed
  ``‖(vx, vy)‖`` [m/s], the longitudinal acceleration arriving at frame t [m/s²]:
  ``initial_accel`` at frame 0, the action ``a_{t−1}`` after it).

Why ``context`` is the default: the likelihood ``P(u | α, w)`` is a normalised density of the
actions u only if the weights w do not depend on u. With ``trajectory`` inputs they do (w is a
function of the very actions it weights), so the weighted "likelihood" is no longer a density
and can grow without the model being better: on windows drawn with ``w_t = 1``, whose true
held-out gain from any re-weighting is ≤ 0, trajectory attention "gained" +0.39 nats per
held-out window (purely quadratic reward, where the Laplace likelihood is exact). Context
inputs keep it a density (tests/workflows/test_reward_learning.py checks both directions: no gain on w = 1 data, a
gain on data drawn with context-dependent weights).

Each feature is **normalised per window**: centred on its window mean and divided by
``max(std over the window, floor)`` (floors: :attr:`TemporalAttention.FLOORS`), so a nearly
constant feature is not blown up into noise and the encoder sees the *shape* of the episode,
not the road position.

Encoder: ``E = L_e(τ)`` (4 → d_x = 64), ``Q = E W_q``, ``K = E W_k`` (d_k = 64),
``V = E W_v`` (d_v = d_x), ``A = softmax(Q Kᵀ / √d_k)`` row-wise over the H steps, ``C = A V``.

From H frames to T = H − 1 reward steps: the reward of step t (t = 0 … T−1) is evaluated at
the state reached by action ``a_t``, i.e. frame t + 1, so step t takes the context row
``c_{t+1}``. A linear head ``L_w: d_v → 1`` gives a score per step and

    w = T · softmax_t(L_w(c_{t+1}))     (w_t > 0, Σ_t w_t = T)

so the weights redistribute the window's reward over its steps without changing its total
scale (a free scale would be confounded with θ). The head is initialised at zero, so a fresh
module gives ``w_t = 1`` (attention off) exactly and training starts from the plain model.

Register with Pyro (``pyro.module``) through :meth:`TemporalAttention.register` when the module
is used in a Pyro model; state is saved as JSON (no pickle).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torch import nn

__all__ = ["TemporalAttention"]


class TemporalAttention(nn.Module):
    """Temporal self-attention over a window's H frames → per-step weights (N, H − 1).

    Parameters
    ----------
    d_in : input features per frame (4).
    d_x : embedding size of L_e (64).
    d_k : query/key size of L_q, L_k (64); L_v maps to d_x.
    inputs : ``"context"`` (default; neighbours around the ego's constant-velocity reference)
        or ``"trajectory"`` (the paper's ego ``[x, y, v, a]``; see the module docstring).
    """

    INPUTS = ("context", "trajectory")
    FLOORS = {"context": (1.0, 0.25, 0.25, 0.5),  # [m, m, m/s, count]
              "trajectory": (1.0, 0.1, 0.5, 0.25)}  # [m, m, m/s, m/s^2] minimum per-window scales
    NEAR = 30.0  # [m] radius of the neighbour count
    FAR = 100.0  # [m] Δx when no neighbour is present

    def __init__(self, d_in: int = 4, d_x: int = 64, d_k: int = 64, inputs: str = "context"):
        super().__init__()
        if inputs not in self.INPUTS:
            raise ValueError(f"TemporalAttention: inputs must be one of {self.INPUTS}, found {inputs!r}")
        if int(d_in) != 4:
            raise ValueError(f"TemporalAttention: d_in must be 4 (four features per frame), found {d_in}")
        self.inputs = inputs
        self.d_in, self.d_x, self.d_k = int(d_in), int(d_x), int(d_k)
        self.L_e = nn.Linear(d_in, d_x)
        self.L_q = nn.Linear(d_x, d_k, bias=False)
        self.L_k = nn.Linear(d_x, d_k, bias=False)
        self.L_v = nn.Linear(d_x, d_x, bias=False)
        self.L_w = nn.Linear(d_x, 1)
        nn.init.zeros_(self.L_w.weight)
        nn.init.zeros_(self.L_w.bias)
        self.double()

    # ------------------------------------------------------------------ inputs
    def features(self, windows) -> torch.Tensor:
        """Per-window normalised features per frame, (N, H, 4) float64 (module docstring)."""
        f = self._raw_features(windows)
        mean = f.mean(1, keepdim=True)
        std = f.std(1, keepdim=True, unbiased=False)
        floor = torch.tensor(self.FLOORS[self.inputs], dtype=torch.float64)
        return (f - mean) / torch.maximum(std, floor)

    def _raw_features(self, windows) -> torch.Tensor:
        s = windows.states.to(torch.float64)
        if self.inputs == "trajectory":
            v = torch.sqrt(s[..., 2] ** 2 + s[..., 3] ** 2)
            a = torch.cat([windows.initial_accel[:, None, 0].to(torch.float64),
                           windows.actions[..., 0].to(torch.float64)], 1)
            return torch.stack([s[..., 0], s[..., 1], v, a], -1)
        H = s.shape[1]
        tt = windows.dt * torch.arange(H, dtype=torch.float64)
        ref = s[:, :1, :2] + s[:, :1, 2:4] * tt[None, :, None]  # (N, H, 2) constant velocity
        nb = windows.neighbours.to(torch.float64)  # (N, K, H, 4)
        mask = windows.neighbour_mask  # (N, K, H)
        if nb.shape[1] == 0:
            n = s.shape[0]
            return torch.stack([torch.full((n, H), self.FAR, dtype=torch.float64),
                                torch.zeros(n, H, dtype=torch.float64),
                                torch.zeros(n, H, dtype=torch.float64),
                                torch.zeros(n, H, dtype=torch.float64)], -1)
        d = nb[..., :2] - ref[:, None]  # (N, K, H, 2)
        dist = torch.where(mask, d.norm(dim=-1), torch.full_like(d[..., 0], math.inf))
        k = dist.argmin(1)  # (N, H) nearest neighbour per frame
        take = lambda x: x.gather(1, k[:, None]).squeeze(1)  # noqa: E731  (N, K, H) → (N, H)
        present = torch.isfinite(take(dist))
        none = torch.zeros_like(dist[:, 0])
        dx = torch.where(present, take(d[..., 0]), none + self.FAR)
        dy = torch.where(present, take(d[..., 1]), none)
        dvx = torch.where(present, take(nb[..., 2]) - s[:, :1, 2], none)
        count = (dist < self.NEAR).sum(1).to(torch.float64)
        return torch.stack([dx, dy, dvx, count], -1)

    # ------------------------------------------------------------------ forward
    def attention(self, feats: torch.Tensor):
        """Attention matrix A (N, H, H) and context C (N, H, d_x) for features (N, H, 4)."""
        E = self.L_e(feats)
        Q, K, V = self.L_q(E), self.L_k(E), self.L_v(E)
        A = torch.softmax(Q @ K.transpose(-1, -2) / math.sqrt(self.d_k), -1)
        return A, A @ V

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """Per-step weights w (N, T = H − 1): positive, each row sums to T."""
        _, C = self.attention(feats)
        scores = self.L_w(C[:, 1:]).squeeze(-1)
        T = scores.shape[-1]
        return T * torch.softmax(scores, -1)

    def step_weights(self, windows) -> torch.Tensor:
        """``w`` (N, H − 1) for Windows (pass as ``step_weights=`` to estimate / the likelihood)."""
        return self(self.features(windows))

    # ------------------------------------------------------------------ Pyro / files
    def register(self, name: str = "temporal_attention"):
        """``pyro.module(name, self)``: put the parameters in Pyro's param store (for Pyro
        models / SVI) and return the module."""
        import pyro

        return pyro.module(name, self, update_module_params=True)

    def state_json(self) -> dict:
        """A JSON-serialisable dict: sizes and every parameter as nested lists."""
        return {
            "format": "svo-infer-attention/1",
            "d_in": self.d_in, "d_x": self.d_x, "d_k": self.d_k, "inputs": self.inputs,
            "state": {k: v.detach().cpu().double().tolist() for k, v in self.state_dict().items()},
        }

    @classmethod
    def from_json(cls, d: dict) -> TemporalAttention:
        if d.get("format") != "svo-infer-attention/1":
            raise ValueError(f"not an svo-infer attention file (format={d.get('format')!r})")
        m = cls(d["d_in"], d["d_x"], d["d_k"], inputs=d.get("inputs", "trajectory"))
        m.load_state_dict({k: torch.tensor(v, dtype=torch.float64) for k, v in d["state"].items()})
        return m

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.state_json()))

    @classmethod
    def load(cls, path) -> TemporalAttention:
        return cls.from_json(json.loads(Path(path).read_text()))
