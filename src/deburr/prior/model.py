"""Conditional Diffusion Transformer (encoder-decoder DiT) predicting the noise on a joint trajectory.

Layout (one query = one initial state x0=(q0, v0) and one target tool pose):

* Conditioning tokens: q0 (7), v0 (7), target position (3), target rotation as 6D (first two
  columns of the rotation matrix) and, optionally, a hole-id embedding. Each has its own linear
  embedding plus a learnable type embedding. An encoder (pre-norm transformer layers) turns them
  into a memory (B, M, d). The memory does not depend on the noise level, so it is built once per
  query and reused at every denoising step; its cross-attention keys/values are cached too.
* Trajectory tokens: the N_wp waypoints (normalised joint configurations) are grouped
  ``waypoints_per_token`` at a time (32 waypoints -> 8 tokens of 4 x 7 = 28 numbers), embedded
  linearly, plus a learnable position embedding.
* Decoder: DiT blocks with adaLN-Zero modulation by the timestep embedding (+ a pooled summary of
  the memory), self-attention over trajectory tokens, cross-attention to the memory, MLP.
* Head: linear layer predicting the noise on every waypoint (B, N_wp, 7).

Joint data are normalised inside the model (per-joint range scaling to [-1, 1], stored as buffers),
so the checkpoint carries its own normalisation.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from deburr.models.errors import ConfigError

N_JOINTS = 7


@dataclass
class ModelConfig:
    n_waypoints: int = 32  # N_wp, waypoints per trajectory
    waypoints_per_token: int = 4  # waypoints grouped into one trajectory token
    d_model: int = 64  # transformer width
    n_heads: int = 4
    n_enc_layers: int = 1  # encoder layers over the conditioning tokens (run once per query)
    n_dec_layers: int = 3  # decoder layers (run at every denoising step)
    ff_mult: int = 4  # MLP hidden width = ff_mult * d_model
    n_holes: int = 0  # > 0 adds a hole-id conditioning token (ids 0..n_holes-1)
    n_levels: int = 100  # number of diffusion noise levels (timestep embedding range)
    activation: str = "silu"  # MLP nonlinearity: "silu", "relu" or "gelu" (tanh-GELU is slow on CPU)

    def validate(self) -> "ModelConfig":
        def need(cond: bool, field: str, allowed: str) -> None:
            if not cond:
                raise ConfigError(f"model.{field} = {getattr(self, field)!r}: must be {allowed}")

        need(self.activation in _ACTIVATIONS, "activation", f"one of {sorted(_ACTIVATIONS)}")
        for f in fields(self):
            if f.name == "activation":
                continue
            v = getattr(self, f.name)
            if not isinstance(v, int) or isinstance(v, bool):
                raise ConfigError(f"model.{f.name} = {v!r}: must be an integer")
        need(self.n_waypoints >= 2, "n_waypoints", ">= 2")
        need(1 <= self.waypoints_per_token <= self.n_waypoints, "waypoints_per_token", "in [1, n_waypoints]")
        need(self.n_waypoints % self.waypoints_per_token == 0, "waypoints_per_token",
             f"a divisor of n_waypoints={self.n_waypoints}")
        need(8 <= self.d_model <= 1024, "d_model", "in [8, 1024]")
        # a token carries waypoints_per_token * 7 numbers; a narrower width cannot pass the noise
        # through (the loss then plateaus at the lost fraction of dimensions)
        need(self.d_model >= N_JOINTS * self.waypoints_per_token, "d_model",
             f">= 7 * waypoints_per_token = {N_JOINTS * self.waypoints_per_token}")
        need(self.n_heads >= 1 and self.d_model % self.n_heads == 0, "n_heads", f"a divisor of d_model={self.d_model}")
        need(0 <= self.n_enc_layers <= 12, "n_enc_layers", "in [0, 12]")
        need(1 <= self.n_dec_layers <= 12, "n_dec_layers", "in [1, 12]")
        need(1 <= self.ff_mult <= 8, "ff_mult", "in [1, 8]")
        need(0 <= self.n_holes <= 10000, "n_holes", "in [0, 10000]")
        need(2 <= self.n_levels <= 10000, "n_levels", "in [2, 10000]")
        return self

    @property
    def n_tokens(self) -> int:
        return self.n_waypoints // self.waypoints_per_token

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f.name for f in fields(cls)}
        bad = set(d) - known
        if bad:
            raise ConfigError(f"model: unknown field(s) {sorted(bad)}; allowed: {sorted(known)}")
        return cls(**d).validate()

    def to_dict(self) -> dict:
        return asdict(self)


def canonical_tool_rotation(rot: np.ndarray) -> np.ndarray:
    """The rotation with the same tool axis (third column) and a fixed roll about it: (..., 3, 3).

    The tool is axisymmetric and its roll about the hole axis is free, so the planner's IK picks any
    roll; conditioning on it would make the prior depend on an arbitrary choice that a query cannot
    know. Training and sampling both condition on this canonical rotation (roll chosen as in
    :func:`deburr.models.scene.frame_from_axis`)."""
    rot = np.asarray(rot, dtype=np.float64)
    z = rot[..., :, 2] / np.linalg.norm(rot[..., :, 2], axis=-1, keepdims=True)  # (..., 3)
    ref = np.where(np.abs(z[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    x = ref - z * np.sum(ref * z, axis=-1, keepdims=True)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def rotation_to_6d(rot: np.ndarray | torch.Tensor):
    """First two columns of a rotation matrix, flattened column-major: (..., 3, 3) -> (..., 6)."""
    if isinstance(rot, torch.Tensor):
        return rot[..., :, :2].transpose(-1, -2).reshape(*rot.shape[:-2], 6)
    rot = np.asarray(rot)
    return np.swapaxes(rot[..., :, :2], -1, -2).reshape(*rot.shape[:-2], 6)


def timestep_embedding(t: torch.Tensor, dim: int, n_levels: int) -> torch.Tensor:
    """Sinusoidal embedding of integer noise levels t (B,) -> (B, dim)."""
    half = dim // 2
    # scale levels to [0, 1000) so the frequency range suits any n_levels
    tt = t.to(torch.float32) * (1000.0 / n_levels)  # (B,)
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)  # (half,)
    args = tt[:, None] * freqs[None]  # (B, half)
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)  # (B, 2*half)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb  # (B, dim)


_ACTIVATIONS = {"silu": F.silu, "relu": F.relu, "gelu": F.gelu}


class MLP(nn.Module):
    def __init__(self, d: int, hidden: int, activation: str = "silu"):
        super().__init__()
        self.fc1 = nn.Linear(d, hidden)
        self.fc2 = nn.Linear(hidden, d)
        self.act = _ACTIVATIONS[activation]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class SelfAttention(nn.Module):
    def __init__(self, d: int, n_heads: int):
        super().__init__()
        self.h = n_heads
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, N, d = x.shape
        qkv = self.qkv(x).view(B, N, 3, self.h, d // self.h).permute(2, 0, 3, 1, 4)  # (3, B, H, N, hd)
        y = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (B, H, N, hd)
        return self.out(y.transpose(1, 2).reshape(B, N, d))  # (B, N, d)


class CrossAttention(nn.Module):
    """Queries from trajectory tokens, keys/values from the (cached) conditioning memory."""

    def __init__(self, d: int, n_heads: int):
        super().__init__()
        self.h = n_heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, d)

    def memory_kv(self, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, M, d = memory.shape
        kv = self.kv(memory).view(B, M, 2, self.h, d // self.h).permute(2, 0, 3, 1, 4)  # (2, B, H, M, hd)
        return kv[0], kv[1]

    def forward(self, x: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        B, N, d = x.shape
        q = self.q(x).view(B, N, self.h, d // self.h).transpose(1, 2)  # (B, H, N, hd)
        y = F.scaled_dot_product_attention(q, k, v)  # (B, H, N, hd)
        return self.out(y.transpose(1, 2).reshape(B, N, d))  # (B, N, d)


class EncoderLayer(nn.Module):
    def __init__(self, d: int, n_heads: int, ff_mult: int, activation: str):
        super().__init__()
        self.ln1 = nn.LayerNorm(d)
        self.attn = SelfAttention(d, n_heads)
        self.ln2 = nn.LayerNorm(d)
        self.mlp = MLP(d, ff_mult * d, activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.ln1(x))  # (B, M, d)
        return x + self.mlp(self.ln2(x))  # (B, M, d)


class DecoderBlock(nn.Module):
    """DiT block: adaLN-Zero modulated self-attention and MLP, plus cross-attention to the memory."""

    def __init__(self, d: int, n_heads: int, ff_mult: int, activation: str):
        super().__init__()
        self.ln1 = nn.LayerNorm(d, elementwise_affine=False)
        self.attn = SelfAttention(d, n_heads)
        self.ln_x = nn.LayerNorm(d)
        self.xattn = CrossAttention(d, n_heads)
        self.ln2 = nn.LayerNorm(d, elementwise_affine=False)
        self.mlp = MLP(d, ff_mult * d, activation)

    def forward(self, x: torch.Tensor, mod: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        # x (B, N, d); mod (B, 6, d): shift, 1+scale, gate for attention then MLP; k, v (B, H, M, hd)
        sh1, sc1, g1, sh2, sc2, g2 = mod.unsqueeze(2).unbind(1)  # each (B, 1, d)
        x = torch.addcmul(x, g1, self.attn(torch.addcmul(sh1, self.ln1(x), sc1)))  # (B, N, d)
        x = x + self.xattn(self.ln_x(x), k, v)  # (B, N, d)
        x = torch.addcmul(x, g2, self.mlp(torch.addcmul(sh2, self.ln2(x), sc2)))  # (B, N, d)
        return x


class DenoiserContext:
    """Per-query decoder inputs that do not depend on the noise level (built once per query)."""

    def __init__(self, kv: list[tuple[torch.Tensor, torch.Tensor]], cond: torch.Tensor):
        self.kv = kv  # per decoder layer: k, v each (B, H, M, hd)
        self.cond = cond  # (B, d) pooled memory summary added to the timestep embedding

    @property
    def batch(self) -> int:
        return self.cond.shape[0]

    def repeat_interleave(self, n: int) -> "DenoiserContext":
        return DenoiserContext(
            [(k.repeat_interleave(n, 0), v.repeat_interleave(n, 0)) for k, v in self.kv],
            self.cond.repeat_interleave(n, 0),
        )

    @staticmethod
    def cat(ctxs: list["DenoiserContext"]) -> "DenoiserContext":
        kv = [
            (torch.cat([c.kv[i][0] for c in ctxs]), torch.cat([c.kv[i][1] for c in ctxs]))
            for i in range(len(ctxs[0].kv))
        ]
        return DenoiserContext(kv, torch.cat([c.cond for c in ctxs]))


class DiffusionTransformer(nn.Module):
    """Noise predictor eps_theta(x_t, t | x0, target pose) on normalised joint trajectories."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        d, J, G = cfg.d_model, N_JOINTS, cfg.waypoints_per_token
        # normalisation (set from the training data; identity by default)
        self.register_buffer("q_mean", torch.zeros(J))  # [rad]
        self.register_buffer("q_std", torch.ones(J))  # [rad]
        self.register_buffer("v_std", torch.ones(J))  # [rad/s]
        self.register_buffer("pos_mean", torch.zeros(3))  # [m]
        self.register_buffer("pos_std", torch.ones(3))  # [m]
        # conditioning tokens: q0, v0, target position, target rotation (6D), [hole id]
        self.emb_q0 = nn.Linear(J, d)
        self.emb_v0 = nn.Linear(J, d)
        self.emb_pos = nn.Linear(3, d)
        self.emb_rot = nn.Linear(6, d)
        self.n_cond = 4
        if cfg.n_holes > 0:
            self.emb_hole = nn.Embedding(cfg.n_holes + 1, d)  # last index: unknown hole
            self.n_cond += 1
        self.type_emb = nn.Parameter(torch.randn(self.n_cond, d) * 0.02)  # (M, d)
        self.encoder = nn.ModuleList([EncoderLayer(d, cfg.n_heads, cfg.ff_mult, cfg.activation) for _ in range(cfg.n_enc_layers)])
        self.enc_ln = nn.LayerNorm(d)
        # learned null memory for classifier-free guidance (replaces the encoder output)
        self.null_memory = nn.Parameter(torch.randn(self.n_cond, d) * 0.02)  # (M, d)
        self.cond_pool = nn.Linear(d, d)
        # timestep embedding
        self.t_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        # trajectory tokens
        self.tok_in = nn.Linear(G * J, d)
        self.pos_emb = nn.Parameter(torch.randn(cfg.n_tokens, d) * 0.02)  # (N, d)
        self.blocks = nn.ModuleList([DecoderBlock(d, cfg.n_heads, cfg.ff_mult, cfg.activation) for _ in range(cfg.n_dec_layers)])
        # all adaLN modulations (6 per block + 2 for the final norm) from one linear layer
        self.n_mod = 6 * cfg.n_dec_layers + 2
        self.mod = nn.Linear(d, self.n_mod * d)
        self.ln_out = nn.LayerNorm(d, elementwise_affine=False)
        self.head = nn.Linear(d, G * J)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.normal_(self.t_mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_mlp[2].weight, std=0.02)
        # adaLN-Zero: blocks start as the identity; zero head
        nn.init.zeros_(self.mod.weight)
        nn.init.zeros_(self.mod.bias)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    # ---------------------------------------------------------------- normalisation
    def set_normalization(self, q: np.ndarray, v0: np.ndarray, target_pos: np.ndarray) -> None:
        """Normalisation from training data: q (N, T, 7) [rad], v0 (N, 7) [rad/s], target_pos (N, 3) [m].

        Joints: centre and half-range of the data per joint (``q_mean``/``q_std`` hold centre and
        half-range); v0 and target position: mean/std.
        """
        q = np.asarray(q, dtype=np.float64).reshape(-1, N_JOINTS)
        lo, hi = q.min(0), q.max(0)
        # range scaling: the data's per-joint [min, max] maps to [-1, 1], so clipping the
        # predicted x0 to [-1, 1] in the sampler keeps it inside the seen joint ranges
        self.q_mean.copy_(torch.as_tensor((hi + lo) / 2, dtype=torch.float32))
        self.q_std.copy_(torch.as_tensor(np.maximum((hi - lo) / 2, 1e-2), dtype=torch.float32))  # floor 1e-2 rad
        vs = np.asarray(v0, dtype=np.float64).reshape(-1, N_JOINTS).std(0)
        self.v_std.copy_(torch.as_tensor(np.maximum(vs, 1e-2), dtype=torch.float32))  # floor 1e-2 rad/s
        p = np.asarray(target_pos, dtype=np.float64).reshape(-1, 3)
        self.pos_mean.copy_(torch.as_tensor(p.mean(0), dtype=torch.float32))
        self.pos_std.copy_(torch.as_tensor(np.maximum(p.std(0), 1e-2), dtype=torch.float32))  # floor 1 cm

    def normalize_q(self, q: torch.Tensor) -> torch.Tensor:
        return (q - self.q_mean) / self.q_std  # (..., 7)

    def denormalize_q(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.q_std + self.q_mean  # (..., 7)

    # ---------------------------------------------------------------- conditioning
    def encode(
        self,
        q0: torch.Tensor,  # (B, 7) [rad]
        v0: torch.Tensor,  # (B, 7) [rad/s]
        target_pos: torch.Tensor,  # (B, 3) [m]
        target_rot6d: torch.Tensor,  # (B, 6)
        hole_id: torch.Tensor | None = None,  # (B,) long, or None = unknown
    ) -> torch.Tensor:
        """Conditioning memory (B, M, d); independent of the noise level."""
        toks = [
            self.emb_q0(self.normalize_q(q0)),  # (B, d)
            self.emb_v0(v0 / self.v_std),  # (B, d)
            self.emb_pos((target_pos - self.pos_mean) / self.pos_std),  # (B, d)
            self.emb_rot(target_rot6d),  # (B, d)
        ]
        if self.cfg.n_holes > 0:
            if hole_id is None:
                hole_id = torch.full((q0.shape[0],), self.cfg.n_holes, dtype=torch.long, device=q0.device)
            toks.append(self.emb_hole(hole_id))  # (B, d)
        x = torch.stack(toks, 1) + self.type_emb  # (B, M, d)
        for layer in self.encoder:
            x = layer(x)  # (B, M, d)
        return self.enc_ln(x)  # (B, M, d)

    def null(self, batch: int) -> torch.Tensor:
        return self.null_memory.unsqueeze(0).expand(batch, -1, -1)  # (B, M, d)

    def context(self, memory: torch.Tensor) -> DenoiserContext:
        """Cache what the decoder needs from the memory (B, M, d): cross-attention k/v, pooled cond."""
        kv = [blk.xattn.memory_kv(memory) for blk in self.blocks]
        cond = self.cond_pool(memory.mean(1))  # (B, d)
        return DenoiserContext(kv, cond)

    # ---------------------------------------------------------------- denoiser
    def modulation(self, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """adaLN parameters (B, 6L+2, d) for levels t (B,) and pooled conditioning cond (B, d).

        Rows per block: shift, 1+scale, gate (attention), shift, 1+scale, gate (MLP); last two
        rows: shift, 1+scale of the output norm. Independent of x, so a sampler can compute it
        for all its denoising levels at once.
        """
        d = self.cfg.d_model
        temb = self.t_mlp(timestep_embedding(t, d, self.cfg.n_levels))  # (B, d)
        mod = self.mod(F.silu(temb + cond)).view(-1, self.n_mod, d)  # (B, 6L+2, d)
        return mod + self._scale_offset  # (B, 6L+2, d)

    @property
    def _scale_offset(self) -> torch.Tensor:
        off = torch.zeros(self.n_mod, 1)  # (6L+2, 1)
        off[1 : 6 * self.cfg.n_dec_layers : 3] = 1.0  # 1+scale rows of the blocks
        off[-1] = 1.0  # 1+scale row of the output norm
        return off

    def denoise_mod(self, x: torch.Tensor, mod: torch.Tensor, kv: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        """Predicted noise (B, T, 7) from normalised noisy x (B, T, 7), modulation (B, 6L+2, d), cached k/v."""
        B, T, J = x.shape
        h = self.tok_in(x.reshape(B, self.cfg.n_tokens, -1)) + self.pos_emb  # (B, N, d)
        for i, blk in enumerate(self.blocks):
            h = blk(h, mod[:, 6 * i : 6 * i + 6], kv[i][0], kv[i][1])  # (B, N, d)
        shift, scale = mod[:, -2:-1], mod[:, -1:]  # (B, 1, d) each
        h = torch.addcmul(shift, self.ln_out(h), scale)  # (B, N, d)
        return self.head(h).view(B, T, J)  # (B, T, 7)

    def denoise(self, x: torch.Tensor, t: torch.Tensor, ctx: DenoiserContext) -> torch.Tensor:
        """Predicted noise (B, T, 7) for normalised noisy trajectories x (B, T, 7) at levels t (B,)."""
        return self.denoise_mod(x, self.modulation(t, ctx.cond), ctx.kv)

    def forward(self, x: torch.Tensor, t: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """Training entry: x (B, T, 7) normalised, t (B,), memory (B, M, d) -> eps (B, T, 7)."""
        return self.denoise(x, t, self.context(memory))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
