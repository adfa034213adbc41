"""CDiT: the Conditional Diffusion Transformer of Navigation World Models (Bar et al., CVPR 2025).

A re-implementation with the official state-dict layout (docs/reference.md, CDiT layout), so that the
released ``facebook/nwm`` checkpoints load unchanged and compute what the official code computes:

- target tokens: patch-embedded noisy latent + pos_embed[context_size]
- context tokens: each past latent patch-embedded by the *same* embedder + its own pos_embed slot,
  computed once and re-normalised / re-modulated (never updated) in every block
- c = t_embedder(t) + time_embedder(rel_t) + y_embedder(action)      (summed, not concatenated)
- optional (``context_noise_embedding``, not in the official model): each context frame's tokens also
  get an embedding of the std of the noise added to that frame, so a model trained on noised context
  knows how far to trust each frame (GameNGen's noise augmentation)
- block: self-attention over target tokens -> cross-attention to context tokens (with a learned
  extra key/value) -> MLP, each adaLN-modulated and gated; 11 adaLN chunks in the official order
- learned sigma: the output has 2 * in_channels channels (eps, variance interpolation)

Shapes for the official XL config: x (N, 4, 28, 28), x_cond (N, 4, 4, 28, 28), y (N, 3), t (N,),
rel_t (N,), output (N, 8, 28, 28).
"""
from __future__ import annotations

import functools
import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def modulate(x, shift, scale):
    # x: (N, T, D); shift, scale: (N, D)
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


#################################################################################
#                     Embedding layers for scalars and patches                  #
#################################################################################

class TimestepEmbedder(nn.Module):
    """A scalar (diffusion step, time shift or one action component) -> a vector (DiT/GLIDE)."""

    def __init__(self, hidden_size: int, frequency_embedding_size: int = 256):
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(frequency_embedding_size, hidden_size, bias=True),
            nn.SiLU(),
            nn.Linear(hidden_size, hidden_size, bias=True),
        )
        self.frequency_embedding_size = frequency_embedding_size

    @staticmethod
    def timestep_embedding(t, dim: int, max_period: float = 10000.0):
        """Sinusoidal features of a (N,) tensor, cosines first: (N, dim)."""
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
        args = t.float()[:, None] * freqs[None]
        embedding = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
        if dim % 2:
            embedding = torch.cat([embedding, torch.zeros_like(embedding[:, :1])], dim=-1)
        return embedding

    def forward(self, t):
        return self.mlp(self.timestep_embedding(t, self.frequency_embedding_size))


class ActionEmbedder(nn.Module):
    """(dx, dy, dyaw) -> D: three scalar embedders of sizes D//3, D//3, D - 2(D//3), concatenated."""

    def __init__(self, hidden_size: int):
        super().__init__()
        third = hidden_size // 3
        self.x_emb = TimestepEmbedder(third)
        self.y_emb = TimestepEmbedder(third)
        self.angle_emb = TimestepEmbedder(hidden_size - 2 * third)

    def forward(self, y):
        # y: (N, 3) -> (N, D)
        return torch.cat([self.x_emb(y[:, 0]), self.y_emb(y[:, 1]), self.angle_emb(y[:, 2])], dim=-1)


class PatchEmbed(nn.Module):
    """(N, C, H, W) -> (N, H/p * W/p, D), row-major (timm's PatchEmbed layout: ``proj``)."""

    def __init__(self, patch_size: int, in_channels: int, hidden_size: int):
        super().__init__()
        self.proj = nn.Conv2d(in_channels, hidden_size, kernel_size=patch_size, stride=patch_size, bias=True)

    def forward(self, x):
        return self.proj(x).flatten(2).transpose(1, 2)


#################################################################################
#                              Attention and MLP                                #
#################################################################################

class Attention(nn.Module):
    """Multi-head self-attention with timm's key names (``qkv``, ``proj``)."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=True)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        n, t, d = x.shape
        q, k, v = self.qkv(x).reshape(n, t, 3, self.num_heads, d // self.num_heads).permute(2, 0, 3, 1, 4)
        x = F.scaled_dot_product_attention(q, k, v)  # (N, heads, T, head_dim)
        return self.proj(x.transpose(1, 2).reshape(n, t, d))


class CrossAttention(nn.Module):
    """Cross-attention laid out like ``nn.MultiheadAttention(bias=True, add_bias_kv=True)``.

    The same parameters and the same maths as PyTorch's module (a learned key/value token appended after
    the input projection), computed with scaled_dot_product_attention so it is fast on every device.
    """

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.bias_k = nn.Parameter(torch.empty(1, 1, dim))
        self.bias_v = nn.Parameter(torch.empty(1, 1, dim))
        self.out_proj = nn.Linear(dim, dim, bias=True)
        # PyTorch's own MultiheadAttention initialisation (the official model keeps it).
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.xavier_normal_(self.bias_k)
        nn.init.xavier_normal_(self.bias_v)
        nn.init.zeros_(self.out_proj.bias)

    def project_kv(self, context):
        """Context tokens (N, S, D) -> keys and values (N, heads, S + 1, head_dim), learned token last."""
        n, s, d = context.shape
        w_k, w_v = self.in_proj_weight[d:2 * d], self.in_proj_weight[2 * d:]
        b_k, b_v = self.in_proj_bias[d:2 * d], self.in_proj_bias[2 * d:]
        k = torch.cat([F.linear(context, w_k, b_k), self.bias_k.expand(n, 1, d)], dim=1)
        v = torch.cat([F.linear(context, w_v, b_v), self.bias_v.expand(n, 1, d)], dim=1)
        split = lambda z: z.reshape(n, s + 1, self.num_heads, d // self.num_heads).transpose(1, 2)
        return split(k), split(v)

    def forward(self, query, context):
        n, t, d = query.shape
        q = F.linear(query, self.in_proj_weight[:d], self.in_proj_bias[:d])
        q = q.reshape(n, t, self.num_heads, d // self.num_heads).transpose(1, 2)
        k, v = self.project_kv(context)
        x = F.scaled_dot_product_attention(q, k, v)
        return self.out_proj(x.transpose(1, 2).reshape(n, t, d))


class Mlp(nn.Module):
    """timm's Mlp layout (``fc1``, ``fc2``) with tanh-approximated GELU."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU(approximate="tanh")
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


#################################################################################
#                                 CDiT blocks                                   #
#################################################################################

class CDiTBlock(nn.Module):
    """Self-attention on the target, cross-attention to the context, MLP; adaLN-Zero with 11 chunks."""

    def __init__(self, hidden_size: int, num_heads: int, mlp_ratio: float = 4.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(hidden_size, num_heads)
        self.norm2 = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        self.norm_cond = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        self.cttn = CrossAttention(hidden_size, num_heads)
        self.norm3 = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        self.mlp = Mlp(hidden_size, int(hidden_size * mlp_ratio))
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden_size, 11 * hidden_size, bias=True))

    def forward(self, x, c, x_cond):
        # x: (N, T, D) target tokens; c: (N, D); x_cond: (N, ctx*T, D) context tokens
        (shift_msa, scale_msa, gate_msa, shift_ca_xcond, scale_ca_xcond, shift_ca_x, scale_ca_x,
         gate_ca_x, shift_mlp, scale_mlp, gate_mlp) = self.adaLN_modulation(c).chunk(11, dim=1)
        x = x + gate_msa.unsqueeze(1) * self.attn(modulate(self.norm1(x), shift_msa, scale_msa))
        context = modulate(self.norm_cond(x_cond), shift_ca_xcond, scale_ca_xcond)
        x = x + gate_ca_x.unsqueeze(1) * self.cttn(modulate(self.norm2(x), shift_ca_x, scale_ca_x), context)
        x = x + gate_mlp.unsqueeze(1) * self.mlp(modulate(self.norm3(x), shift_mlp, scale_mlp))
        return x


class FinalLayer(nn.Module):
    """adaLN (shift, scale) -> Linear to patch_size^2 * out_channels."""

    def __init__(self, hidden_size: int, patch_size: int, out_channels: int):
        super().__init__()
        self.norm_final = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(hidden_size, patch_size * patch_size * out_channels, bias=True)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden_size, 2 * hidden_size, bias=True))

    def forward(self, x, c):
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=1)
        return self.linear(modulate(self.norm_final(x), shift, scale))


#################################################################################
#                                    CDiT                                       #
#################################################################################

class CDiT(nn.Module):
    """Conditional Diffusion Transformer over latent frames, with the official public signature."""

    def __init__(self, input_size=32, context_size=2, patch_size=2, in_channels=4, hidden_size=1152,
                 depth=28, num_heads=16, mlp_ratio=4.0, learn_sigma=True, context_noise_embedding=False):
        super().__init__()
        self.input_size = input_size
        self.context_size = context_size
        self.patch_size = patch_size
        self.in_channels = in_channels
        self.out_channels = in_channels * 2 if learn_sigma else in_channels
        self.learn_sigma = learn_sigma
        self.hidden_size = hidden_size
        self.num_heads = num_heads
        num_patches = (input_size // patch_size) ** 2

        self.x_embedder = PatchEmbed(patch_size, in_channels, hidden_size)
        self.t_embedder = TimestepEmbedder(hidden_size)
        self.y_embedder = ActionEmbedder(hidden_size)
        self.time_embedder = TimestepEmbedder(hidden_size)
        # Absent from official checkpoints, so only built when asked for.
        self.context_noise_embedder = TimestepEmbedder(hidden_size) if context_noise_embedding else None
        # One learned table per frame slot: 0..ctx-1 the context (oldest first), ctx the target.
        self.pos_embed = nn.Parameter(torch.zeros(context_size + 1, num_patches, hidden_size))
        self.blocks = nn.ModuleList([CDiTBlock(hidden_size, num_heads, mlp_ratio) for _ in range(depth)])
        self.final_layer = FinalLayer(hidden_size, patch_size, self.out_channels)
        self.initialize_weights()

    def initialize_weights(self):
        def _basic_init(module):
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        self.apply(_basic_init)  # cttn.in_proj_weight is a bare Parameter: it keeps MHA's init
        nn.init.normal_(self.pos_embed, std=0.02)
        w = self.x_embedder.proj.weight.data
        nn.init.xavier_uniform_(w.view(w.shape[0], -1))
        nn.init.zeros_(self.x_embedder.proj.bias)
        for embedder in (self.t_embedder, self.time_embedder, self.y_embedder.x_emb,
                         self.y_embedder.y_emb, self.y_embedder.angle_emb):
            nn.init.normal_(embedder.mlp[0].weight, std=0.02)
            nn.init.normal_(embedder.mlp[2].weight, std=0.02)
        if self.context_noise_embedder is not None:  # zero output: a model fine-tuned from one without it
            nn.init.normal_(self.context_noise_embedder.mlp[0].weight, std=0.02)  # starts unchanged
            nn.init.zeros_(self.context_noise_embedder.mlp[2].weight)
            nn.init.zeros_(self.context_noise_embedder.mlp[2].bias)
        for block in self.blocks:  # adaLN-Zero: every block starts as the identity
            nn.init.zeros_(block.adaLN_modulation[-1].weight)
            nn.init.zeros_(block.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final_layer.adaLN_modulation[-1].weight)
        nn.init.zeros_(self.final_layer.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final_layer.linear.weight)
        nn.init.zeros_(self.final_layer.linear.bias)

    def unpatchify(self, x):
        # (N, T, p*p*C) with feature index (row-in-patch, col-in-patch, channel) -> (N, C, H, W)
        c, p = self.out_channels, self.patch_size
        h = w = int(x.shape[1] ** 0.5)
        x = x.reshape(x.shape[0], h, w, p, p, c)
        x = torch.einsum("nhwpqc->nchpwq", x)
        return x.reshape(x.shape[0], c, h * p, w * p)

    def embed_context(self, x_cond, context_noise=None):
        """Context latents (N, ctx, C, H, W) -> tokens (N, ctx*T, D); shareable across denoising steps.
        ``context_noise`` (N, ctx): the std of the noise in each frame (None: clean), for a model built
        with ``context_noise_embedding``."""
        n, m = x_cond.shape[:2]
        tokens = self.x_embedder(x_cond.flatten(0, 1)).unflatten(0, (n, m)) + self.pos_embed[:m]  # (N, ctx, T, D)
        if self.context_noise_embedder is not None:
            if context_noise is None:
                context_noise = torch.zeros(n, m, device=x_cond.device)
            # x 1000: a std in [0, 1] spans the sinusoid's frequencies as a diffusion step does
            level = self.context_noise_embedder(1000 * context_noise.flatten().to(x_cond.device))  # (N*ctx, D)
            tokens = tokens + level.unflatten(0, (n, m))[:, :, None].to(tokens.dtype)
        elif context_noise is not None and bool((context_noise != 0).any()):
            raise ValueError("this model was built without context_noise_embedding: its context must be clean")
        return tokens.flatten(1, 2)

    def condition(self, t, y, rel_t):
        """c = t-embedding + time-shift embedding (+ action embedding; left out when y is None)."""
        c = self.t_embedder(t) + self.time_embedder(rel_t)
        return c if y is None else c + self.y_embedder(y)

    def forward_with_context(self, x, t, y, context_tokens, rel_t):
        """The denoiser given already-embedded context tokens (see ``embed_context``)."""
        x = self.x_embedder(x) + self.pos_embed[self.context_size]  # (N, T, D)
        c = self.condition(t, y, rel_t)
        for block in self.blocks:
            x = block(x, c, context_tokens)
        return self.unpatchify(self.final_layer(x, c))

    def forward(self, x, t, y, x_cond, rel_t, context_noise=None):
        """x (N, C, H, W) noisy target latent, t (N,) diffusion step, y (N, 3) action or None
        (unlabeled video), x_cond (N, ctx, C, H, W) context latents, rel_t (N,) = k / 128,
        context_noise (N, ctx) or None (see ``embed_context``)."""
        return self.forward_with_context(x, t, y, self.embed_context(x_cond, context_noise), rel_t)


#################################################################################
#                                  CDiT configs                                 #
#################################################################################

# name -> the layout each size is built with: the official four, then two small ones for a 2-core CPU (64
# tokens per frame from 4x16x16 latents at patch 2). The hidden size and depth tell every size apart.
CDIT_SIZES = {
    "CDiT-XL/2": dict(depth=28, hidden_size=1152, patch_size=2, num_heads=16),
    "CDiT-L/2": dict(depth=24, hidden_size=1024, patch_size=2, num_heads=16),
    "CDiT-B/2": dict(depth=12, hidden_size=768, patch_size=2, num_heads=12),
    "CDiT-S/2": dict(depth=12, hidden_size=384, patch_size=2, num_heads=6),
    "CDiT-XS/2": dict(depth=8, hidden_size=256, patch_size=2, num_heads=4),
    "CDiT-Ti/2": dict(depth=6, hidden_size=192, patch_size=2, num_heads=3),
}
CDiT_models = {name: functools.partial(CDiT, **size) for name, size in CDIT_SIZES.items()}


def size_of(state_dict: dict) -> dict | None:
    """The layout a CDiT state dict (prefixes stripped) was built with, read from its shapes: ``name`` (its
    CDIT_SIZES entry, None for a layout none has), depth, hidden_size, patch_size, in_channels, context_size and
    input_size (the latent's side). None when the weights are not a CDiT's at all."""
    patch, pos = state_dict.get("x_embedder.proj.weight"), state_dict.get("pos_embed")
    if patch is None or pos is None or patch.dim() != 4 or pos.dim() != 3:
        return None
    depth = len({key.split(".")[1] for key in state_dict if key.startswith("blocks.")})
    hidden, in_channels, patch_size = int(patch.shape[0]), int(patch.shape[1]), int(patch.shape[2])
    found = {"depth": depth, "hidden_size": hidden, "patch_size": patch_size, "in_channels": in_channels,
             "context_size": int(pos.shape[0]) - 1, "input_size": math.isqrt(int(pos.shape[1])) * patch_size}
    found["name"] = next((name for name, size in CDIT_SIZES.items()
                          if (size["depth"], size["hidden_size"], size["patch_size"]) == (depth, hidden, patch_size)),
                         None)
    return found
