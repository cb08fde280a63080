"""The denoiser: a 1-D temporal U-Net with AdaLN conditioning (paper Sec. III-D, Table I).

Input x_t (B, Tf, 2) is treated as 2 channels over Tf = 25 time steps. The encoder has one
residual block per level with channels ``channels`` (64-128-256-512) and dilations
``dilations`` (1-2-4-8), kernel 3, and a stride-2 downsampling between levels (25 → 13 → 7
→ 4); a middle block at the bottom (the fifth block of the paper's "depth 5"); the decoder
mirrors it with skip connections and upsamples by interpolation to the skip's length.

Every residual block is modulated by AdaLN: GroupNorm without affine parameters, then
``h · (1 + scale) + shift`` with (scale, shift) a zero-initialised linear map of the
conditioning vector c (dim ``cond_dim`` = 64). c is an MLP of the concatenation of

* the diffusion time u = t/T (sinusoidal embedding),
* the SVO embedding E(α) (dim ``svo_dim`` = 16) of (cos α, sin α) — if ``use_svo``,
* the history encoding (target MLP over 15 × 4, neighbours' MLP with masked mean pooling;
  the ego's history is the first "neighbour") — if ``use_history``,
* the ego-plan encoding (MLP over 25 × 2) — if ``use_plan``.

A switched-off input is absent from the network (not zeroed), for the paper's ablations.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["DiffusionConfig", "TemporalUNet", "silu_mlp"]


@dataclass
class DiffusionConfig:
    """Model and schedule configuration; the defaults are the paper's Table I.

    Parameters
    ----------
    history_len, future_len : int, default 15, 25
        T_h and T_f [frames at 0.2 s].
    in_features : int, default 4
        Per-frame history features [x, y, v, a].
    out_dim : int, default 2
        [x, y].
    steps : int, default 200
        Diffusion steps T (the curriculum ends here).
    schedule_offset : float, default 0.008
        Cosine schedule offset s.
    channels : tuple of int, default (64, 128, 256, 512)
    dilations : tuple of int, default (1, 2, 4, 8)
        One per level; ``len(dilations) == len(channels)``.
    kernel_size : int, default 3
    svo_dim : int, default 16
        Size of E(α).
    cond_dim : int, default 64
        AdaLN conditioning size.
    hidden_dim : int, default 64
        Width of the history and plan encoders.
    groups : int, default 8
        GroupNorm groups (reduced to a divisor of the channel count when needed).
    use_svo, use_plan, use_history : bool, default True
        Switch each conditioning input off for the ablations.
    """

    history_len: int = 15
    future_len: int = 25
    in_features: int = 4
    out_dim: int = 2
    steps: int = 200
    schedule_offset: float = 0.008
    channels: tuple = field(default_factory=lambda: (64, 128, 256, 512))
    dilations: tuple = field(default_factory=lambda: (1, 2, 4, 8))
    kernel_size: int = 3
    svo_dim: int = 16
    cond_dim: int = 64
    hidden_dim: int = 64
    groups: int = 8
    use_svo: bool = True
    use_plan: bool = True
    use_history: bool = True

    def __post_init__(self):
        self.channels = tuple(int(c) for c in self.channels)
        self.dilations = tuple(int(d) for d in self.dilations)
        if len(self.channels) != len(self.dilations):
            raise ValueError(
                f"DiffusionConfig: {len(self.channels)} channel widths but "
                f"{len(self.dilations)} dilations"
            )
        if self.kernel_size % 2 != 1:
            raise ValueError(f"DiffusionConfig: kernel_size must be odd, found {self.kernel_size}")

    def to_dict(self) -> dict:
        """Plain dict (lists, not tuples) that ``torch.load(weights_only=True)`` accepts."""
        d = asdict(self)
        d["channels"], d["dilations"] = list(self.channels), list(self.dilations)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> DiffusionConfig:
        return cls(**d)


def sinusoidal(u: torch.Tensor, dim: int, scale: float = 1000.0) -> torch.Tensor:
    """Transformer-style sinusoidal embedding of u ∈ [0, 1] (scaled by ``scale``)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    arg = (u.float() * scale)[:, None] * freqs[None, :]
    return torch.cat([arg.sin(), arg.cos()], dim=-1)


def _groups(c: int, g: int) -> int:
    g = min(g, c)
    while c % g:
        g -= 1
    return g


class AdaLNResBlock(nn.Module):
    """Two dilated convolutions, each after an AdaLN-modulated GroupNorm, with a residual."""

    def __init__(self, c_in, c_out, cond_dim, kernel, dilation, groups):
        super().__init__()
        pad = dilation * (kernel - 1) // 2
        self.norm1 = nn.GroupNorm(_groups(c_in, groups), c_in, affine=False)
        self.conv1 = nn.Conv1d(c_in, c_out, kernel, padding=pad, dilation=dilation)
        self.norm2 = nn.GroupNorm(_groups(c_out, groups), c_out, affine=False)
        self.conv2 = nn.Conv1d(c_out, c_out, kernel, padding=pad, dilation=dilation)
        self.mod = nn.Linear(cond_dim, 2 * c_in + 2 * c_out)
        nn.init.zeros_(self.mod.weight)
        nn.init.zeros_(self.mod.bias)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.c_in, self.c_out = c_in, c_out

    def forward(self, x, c):
        s1, b1, s2, b2 = torch.split(
            self.mod(F.silu(c)), [self.c_in, self.c_in, self.c_out, self.c_out], dim=-1
        )
        h = self.norm1(x) * (1 + s1[..., None]) + b1[..., None]
        h = self.conv1(F.silu(h))
        h = self.norm2(h) * (1 + s2[..., None]) + b2[..., None]
        h = self.conv2(F.silu(h))
        return h + self.skip(x)


def silu_mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    """A one-hidden-layer MLP ``Linear(d_in, d_hidden) → SiLU → Linear(d_hidden, d_out)``
    (the denoiser's and the regressor's encoders); maps (..., d_in) to (..., d_out)."""
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.SiLU(), nn.Linear(d_hidden, d_out))


class TemporalUNet(nn.Module):
    """ε_φ(x_t, u, ψ): predicts the noise in x_t (B, Tf, 2) given the conditioning ψ.

    ``forward(x, u, alpha=None, target=None, others=None, others_mask=None, plan=None)``:
    x (B, Tf, 2); u (B,) = t/T; alpha (B,) [rad]; target (B, Th, 4); others (B, K', Th, 4)
    with others_mask (B, K', Th); plan (B, Tf, 2). Inputs for switched-off conditioning are
    ignored and may be None.
    """

    def __init__(self, config: DiffusionConfig | None = None):
        super().__init__()
        cfg = self.config = config or DiffusionConfig()
        h, cd = cfg.hidden_dim, cfg.cond_dim
        self.time_dim = cd
        self.time_mlp = silu_mlp(cd, cd, cd)
        cond_in = cd
        if cfg.use_svo:
            self.svo_embed = silu_mlp(2, cfg.svo_dim, cfg.svo_dim)
            cond_in += cfg.svo_dim
        if cfg.use_history:
            flat = cfg.history_len * cfg.in_features
            self.target_enc = silu_mlp(flat, h, h)
            self.other_enc = silu_mlp(flat + cfg.history_len, h, h)
            self.hist_out = silu_mlp(2 * h, h, h)
            cond_in += h
        if cfg.use_plan:
            self.plan_enc = silu_mlp(cfg.future_len * cfg.out_dim, h, h)
            cond_in += h
        self.cond_mlp = silu_mlp(cond_in, cd, cd)

        chans, dils, k, g = cfg.channels, cfg.dilations, cfg.kernel_size, cfg.groups
        self.inp = nn.Conv1d(cfg.out_dim, chans[0], k, padding=k // 2)
        self.down_blocks = nn.ModuleList()
        self.downsample = nn.ModuleList()
        c_prev = chans[0]
        for i, (c, d) in enumerate(zip(chans, dils, strict=True)):
            self.down_blocks.append(AdaLNResBlock(c_prev, c, cd, k, d, g))
            last = i == len(chans) - 1
            self.downsample.append(nn.Identity() if last else nn.Conv1d(c, c, 3, 2, 1))
            c_prev = c
        self.mid = AdaLNResBlock(chans[-1], chans[-1], cd, k, 1, g)
        self.up_blocks = nn.ModuleList()
        for i in reversed(range(len(chans))):
            c_out = chans[i - 1] if i > 0 else chans[0]
            self.up_blocks.append(AdaLNResBlock(c_prev + chans[i], c_out, cd, k, dils[i], g))
            c_prev = c_out
        self.out_norm = nn.GroupNorm(_groups(c_prev, g), c_prev)
        self.out = nn.Conv1d(c_prev, cfg.out_dim, k, padding=k // 2)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    # ------------------------------------------------------------------ conditioning
    def context(self, alpha=None, target=None, others=None, others_mask=None, plan=None):
        """The encoded conditioning ψ without the time (B, ·); computed once per sampling run."""
        cfg = self.config
        parts = []
        if cfg.use_svo:
            if alpha is None:
                raise ValueError("this model conditions on SVO (use_svo=True): pass alpha")
            a = alpha.float()
            parts.append(self.svo_embed(torch.stack([a.cos(), a.sin()], -1)))
        if cfg.use_history:
            if target is None or others is None or others_mask is None:
                raise ValueError("this model conditions on the history: pass target/others/mask")
            b = target.shape[0]
            ht = self.target_enc(target.reshape(b, -1))
            m = others_mask.float()
            o = torch.cat([others.reshape(b, others.shape[1], -1), m], -1)
            ho = self.other_enc(o)
            present = (m.sum(-1) > 0).float()[..., None]
            pooled = (ho * present).sum(1) / present.sum(1).clamp(min=1.0)
            parts.append(self.hist_out(torch.cat([ht, pooled], -1)))
        if cfg.use_plan:
            if plan is None:
                raise ValueError("this model conditions on the ego plan (use_plan=True): pass plan")
            parts.append(self.plan_enc(plan.reshape(plan.shape[0], -1)))
        if not parts:
            return torch.zeros(0)
        return torch.cat(parts, -1)

    def forward(
        self, x, u, alpha=None, target=None, others=None, others_mask=None, plan=None, context=None
    ):
        """Predicted noise (B, Tf, 2). ``context`` (from :meth:`context`) skips re-encoding ψ."""
        if context is None:
            context = self.context(alpha, target, others, others_mask, plan)
        parts = [self.time_mlp(sinusoidal(u, self.time_dim))]
        if context.numel():
            parts.append(context.to(parts[0].dtype))
        c = self.cond_mlp(torch.cat(parts, -1))
        return self._unet(x, c)

    def _unet(self, x, c):
        h = self.inp(x.transpose(1, 2))
        skips = []
        for block, down in zip(self.down_blocks, self.downsample, strict=True):
            h = block(h, c)
            skips.append(h)
            h = down(h)
        h = self.mid(h, c)
        for block in self.up_blocks:
            s = skips.pop()
            if h.shape[-1] != s.shape[-1]:
                h = F.interpolate(h, size=s.shape[-1], mode="nearest")
            h = block(torch.cat([h, s], 1), c)
        h = self.out(F.silu(self.out_norm(h)))
        return h.transpose(1, 2)
