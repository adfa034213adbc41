"""NoMaD: a goal-masked diffusion policy (Sridhar et al., 2023), re-implemented with the official layout.

Reference: docs/reference.md, NoMaD architecture, NoMaD actions, NoMaD checkpoints, NoMaD quirks.

    obs frames (B, C+1, 3, H, W) --obs_encoder (shared per frame)--> C+1 tokens  \
    [current obs | goal] (B, 6, H, W) --goal_encoder (early fusion)--> 1 token   -- + sinusoidal PE
        -> 4-layer pre-LN transformer (goal token key-masked when the goal is masked)
        -> masked mean over tokens -> obs_cond (B, d)
    obs_cond -> dist_pred_net -> temporal distance to the goal (B, 1)
    obs_cond -> ConditionalUnet1D eps-prediction, DDPM K = 10 (squaredcos_cap_v2, x0 clipped to [-1, 1])
        -> T = 8 normalised per-step deltas (dx, dy) -> unnormalise (official action_stats), cumsum
        -> waypoints (T, 2) in spacing units, robot frame at the current obs (x forward, y left)

Presets: ``official`` (EfficientNet-B0 x2 with GroupNorm, d = 256, 96x96, C = 3; its state dict matches
``tests/fixtures/reference_vectors/nomad_state_dict_keys.txt`` key for key and shape for shape, so the released
``nomad.pth`` loads strictly) and ``tiny`` (four stride-2 conv blocks per encoder, d = 128, 2 layers,
64x64: same interface, trainable on this CPU).

EfficientNet-B0 is written here under efficientnet_pytorch's module names (no dependency): GroupNorm
(C // 16 groups) in place of BatchNorm as NoMaD does, Swish, SE ratio 0.25, drop-connect 0.2 x block
index / 16 (training only) and TF "same" static padding — stride 1: symmetric (k - 1) / 2; stride 2:
(k - 2) split with the extra pixel right/bottom, which is what efficientnet_pytorch computes for 224²
and for any even input (96 -> 48 -> 24 -> 12 -> 6 -> 3).

Images enter as float tensors in [-1, 1] (the project's convention) and are resized to the preset's
size and ImageNet-normalised inside (:meth:`NoMaD.preprocess`), as the official pipeline feeds them.

This module is pure torch (docs/design.md, Layout: ``nwm/models`` imports nothing else of ``nwm``). Its sampler returns
the diffusion's raw output, normalised per-step deltas; what uses the project's action convention lives
elsewhere: unit conversions, the policy interface and checkpoint loading in :mod:`nwm.planning.policy`,
the dataset, loss and training loop in :mod:`nwm.train.policy` (``nwm train policy CONFIG``).
"""
from __future__ import annotations

import math
import re

import torch
import torch.nn as nn
import torch.nn.functional as F

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# Keys of the official state dict that the model never uses; a loader may accept their absence.
IGNORABLE_KEYS = (re.compile(r"\._fc\."), re.compile(r"^vision_encoder\.sa_layer\."),
                  re.compile(r"^vision_encoder\.positional_encoding\.pos_enc$"))

PRESETS = {
    "official": dict(encoder="efficientnet-b0", encoding_size=256, context_size=3, len_traj_pred=8, image_size=96,
                     heads=4, layers=4, ff_factor=4, down_dims=(64, 128, 256), step_embed_dim=256,
                     kernel_size=3, n_groups=8, num_diffusion_iters=10),
    "tiny": dict(encoder="conv", conv_channels=(16, 32, 64, 128), encoding_size=128, context_size=3,
                 len_traj_pred=8, image_size=64, heads=2, layers=2, ff_factor=4, down_dims=(32, 64, 128),
                 step_embed_dim=64, kernel_size=3, n_groups=8, num_diffusion_iters=10),
}


#################################################################################
#                  EfficientNet-B0 (efficientnet_pytorch key layout)            #
#################################################################################

# (repeats, kernel, stride, expand ratio, in filters, out filters) of the seven B0 stages
B0_STAGES = ((1, 3, 1, 1, 32, 16), (2, 3, 2, 6, 16, 24), (2, 5, 2, 6, 24, 40), (3, 3, 2, 6, 40, 80),
             (3, 5, 1, 6, 80, 112), (4, 5, 2, 6, 112, 192), (1, 3, 1, 6, 192, 320))
B0_DROP_CONNECT = 0.2
B0_DROPOUT = 0.2


class Conv2dSame(nn.Conv2d):
    """nn.Conv2d with TF-"same" static padding for even inputs (see the module docstring)."""

    def __init__(self, in_channels, out_channels, kernel_size, stride=1, groups=1, bias=False):
        super().__init__(in_channels, out_channels, kernel_size, stride=stride, groups=groups, bias=bias)
        total = max(kernel_size - stride, 0) if stride > 1 else kernel_size - 1
        self._pad = (total // 2, total - total // 2) * 2  # (left, right, top, bottom)

    def forward(self, x):
        return super().forward(F.pad(x, self._pad))


def _gn(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(channels // 16, channels)  # NoMaD's BatchNorm -> GroupNorm swap


class MBConvBlock(nn.Module):
    """Inverted residual: expand 1x1 -> depthwise kxk -> squeeze-excite -> project 1x1 (+ skip)."""

    def __init__(self, kernel, stride, expand, in_filters, out_filters, drop_connect):
        super().__init__()
        mid = in_filters * expand
        if expand != 1:
            self._expand_conv = Conv2dSame(in_filters, mid, 1)
            self._bn0 = _gn(mid)
        self._depthwise_conv = Conv2dSame(mid, mid, kernel, stride=stride, groups=mid)
        self._bn1 = _gn(mid)
        squeezed = max(1, int(in_filters * 0.25))
        self._se_reduce = Conv2dSame(mid, squeezed, 1, bias=True)
        self._se_expand = Conv2dSame(squeezed, mid, 1, bias=True)
        self._project_conv = Conv2dSame(mid, out_filters, 1)
        self._bn2 = _gn(out_filters)
        self.expand, self.skip = expand, stride == 1 and in_filters == out_filters
        self.drop_connect = drop_connect

    def forward(self, inputs):
        x = inputs
        if self.expand != 1:
            x = F.silu(self._bn0(self._expand_conv(x)))
        x = F.silu(self._bn1(self._depthwise_conv(x)))
        s = F.adaptive_avg_pool2d(x, 1)
        x = torch.sigmoid(self._se_expand(F.silu(self._se_reduce(s)))) * x
        x = self._bn2(self._project_conv(x))
        if self.skip:
            if self.training and self.drop_connect > 0:  # stochastic depth, per sample
                keep = 1 - self.drop_connect
                mask = torch.floor(keep + torch.rand(x.shape[0], 1, 1, 1, dtype=x.dtype, device=x.device))
                x = x / keep * mask
            x = x + inputs
        return x


class EfficientNetB0(nn.Module):
    """(N, in_channels, H, W) -> pooled features (N, 1280). ``_fc`` exists for key compatibility only."""

    feature_dim = 1280

    def __init__(self, in_channels: int = 3):
        super().__init__()
        self._conv_stem = Conv2dSame(in_channels, 32, 3, stride=2)
        self._bn0 = _gn(32)
        specs = [(k, s if r == 0 else 1, e, i if r == 0 else o, o)
                 for (n, k, s, e, i, o) in B0_STAGES for r in range(n)]
        self._blocks = nn.ModuleList([MBConvBlock(*spec, B0_DROP_CONNECT * idx / len(specs))
                                      for idx, spec in enumerate(specs)])
        self._conv_head = Conv2dSame(320, 1280, 1)
        self._bn1 = _gn(1280)
        self._avg_pooling = nn.AdaptiveAvgPool2d(1)
        self._dropout = nn.Dropout(B0_DROPOUT)
        self._fc = nn.Linear(1280, 1000)  # the ImageNet classifier: never used by NoMaD

    def extract_features(self, x):
        x = F.silu(self._bn0(self._conv_stem(x)))
        for block in self._blocks:
            x = block(x)
        return F.silu(self._bn1(self._conv_head(x)))  # (N, 1280, H/32, W/32)

    def features(self, x):
        return self._dropout(self._avg_pooling(self.extract_features(x)).flatten(1))


class TinyConvEncoder(nn.Module):
    """The CPU stand-in: stride-2 conv blocks (Conv3x3 -> GroupNorm -> SiLU), global average pool."""

    def __init__(self, in_channels: int = 3, channels=(16, 32, 64, 128)):
        super().__init__()
        layers, c = [], in_channels
        for out in channels:
            layers += [nn.Conv2d(c, out, 3, stride=2, padding=1), nn.GroupNorm(min(8, out // 4), out), nn.SiLU()]
            c = out
        self.net = nn.Sequential(*layers)
        self.feature_dim = c

    def features(self, x):
        return self.net(x).mean(dim=(2, 3))  # (N, channels[-1])


#################################################################################
#                      Vision encoder with goal masking (NoMaD_ViNT)            #
#################################################################################

class PositionalEncoding(nn.Module):
    """Fixed sinusoidal PE (sin on even dims, cos on odd), kept as the buffer ``pos_enc`` (1, L, d)."""

    def __init__(self, d_model: int, max_len: int):
        super().__init__()
        position = torch.arange(max_len, dtype=torch.float32)[:, None]
        div = torch.exp(torch.arange(0, d_model, 2, dtype=torch.float32) * (-math.log(10000.0) / d_model))
        pe = torch.zeros(max_len, d_model)
        pe[:, 0::2] = torch.sin(position * div)
        pe[:, 1::2] = torch.cos(position * div)
        self.register_buffer("pos_enc", pe[None])

    def forward(self, x):
        return x + self.pos_enc[:, :x.shape[1]]


class VisionEncoder(nn.Module):
    """obs (B, 3(C+1), H, W) ImageNet-normalised, goal (B, 3, H, W), goal_mask (B,) {0 goal, 1 masked}
    -> obs_cond (B, d). Official names: obs_encoder, goal_encoder, compress_*, positional_encoding,
    sa_layer (the template nn.TransformerEncoder copies; unused itself), sa_encoder."""

    def __init__(self, cfg: dict):
        super().__init__()
        d, self.context_size = cfg["encoding_size"], cfg["context_size"]
        if cfg["encoder"] == "efficientnet-b0":
            self.obs_encoder, self.goal_encoder = EfficientNetB0(3), EfficientNetB0(6)
        elif cfg["encoder"] == "conv":
            self.obs_encoder = TinyConvEncoder(3, cfg["conv_channels"])
            self.goal_encoder = TinyConvEncoder(6, cfg["conv_channels"])
        else:
            raise ValueError(f"unknown NoMaD encoder {cfg['encoder']!r}; use 'efficientnet-b0' or 'conv'")
        self.compress_obs_enc = nn.Linear(self.obs_encoder.feature_dim, d)
        self.compress_goal_enc = nn.Linear(self.goal_encoder.feature_dim, d)
        tokens = self.context_size + 2
        self.positional_encoding = PositionalEncoding(d, tokens)
        self.sa_layer = nn.TransformerEncoderLayer(d, cfg["heads"], cfg["ff_factor"] * d, activation="gelu",
                                                   batch_first=True, norm_first=True)
        self.sa_encoder = nn.TransformerEncoder(self.sa_layer, cfg["layers"], enable_nested_tensor=False)
        # masked mean: goal visible -> all tokens weigh 1; masked -> goal 0, the others tokens/(tokens-1)
        avg = torch.ones(2, tokens)
        avg[1, -1], avg[1, :-1] = 0.0, tokens / (tokens - 1)
        self.register_buffer("avg_pool_mask", avg, persistent=False)

    def forward(self, obs_img, goal_img, goal_mask):
        b, frames = obs_img.shape[0], self.context_size + 1
        obs = obs_img.reshape(b, frames, 3, *obs_img.shape[-2:]).transpose(0, 1).flatten(0, 1)  # frame-major
        obs_tokens = self.compress_obs_enc(self.obs_encoder.features(obs)).reshape(frames, b, -1).transpose(0, 1)
        obsgoal = torch.cat([obs_img[:, -3:], goal_img], dim=1)                                  # (B, 6, H, W)
        goal_token = self.compress_goal_enc(self.goal_encoder.features(obsgoal))[:, None]
        tokens = self.positional_encoding(torch.cat([obs_tokens, goal_token], 1))                # (B, C+2, d)
        masked = goal_mask.long()
        padding = torch.zeros_like(tokens[..., 0], dtype=torch.bool)
        padding[:, -1] = masked.bool()
        out = self.sa_encoder(tokens, src_key_padding_mask=padding)
        return (out * self.avg_pool_mask[masked][..., None]).mean(1)


#################################################################################
#                ConditionalUnet1D (diffusion_policy key layout)                #
#################################################################################

class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t):
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * -(math.log(10000) / (half - 1)))
        args = t.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish; ``block.0`` conv, ``block.1`` norm."""

    def __init__(self, in_channels, out_channels, kernel_size, n_groups=8):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
                                   nn.GroupNorm(n_groups, out_channels), nn.Mish())

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with a FiLM bias (Mish -> Linear(cond)) added between them, plus the residual."""

    def __init__(self, in_channels, out_channels, cond_dim, kernel_size=3, n_groups=8):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(in_channels, out_channels, kernel_size, n_groups),
                                     Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)])
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, out_channels))
        self.residual_conv = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x, cond):
        # x: (B, C_in, T), cond: (B, cond_dim)
        out = self.blocks[0](x) + self.cond_encoder(cond)[..., None]
        return self.blocks[1](out) + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)  # (B, C, T) -> (B, C, T/2)


class Upsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)  # (B, C, T) -> (B, C, 2T)


class ConditionalUnet1D(nn.Module):
    """eps-prediction over (B, T, input_dim) action sequences given a global conditioning vector.
    T must be divisible by 2^(len(down_dims) - 1)."""

    def __init__(self, input_dim, global_cond_dim, step_embed_dim=256, down_dims=(256, 512, 1024),
                 kernel_size=3, n_groups=8):
        super().__init__()
        dims = [input_dim, *down_dims]
        in_out = list(zip(dims[:-1], dims[1:]))
        cond_dim = step_embed_dim + global_cond_dim
        block = lambda i, o: ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups)
        self.mid_modules = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(step_embed_dim), nn.Linear(step_embed_dim, step_embed_dim * 4), nn.Mish(),
            nn.Linear(step_embed_dim * 4, step_embed_dim))
        # both up levels upsample: the library's is_last test never fires there (docs/reference.md, NoMaD architecture)
        self.up_modules = nn.ModuleList([
            nn.ModuleList([block(o * 2, i), block(i, i), Upsample1d(i)])
            for i, o in reversed(in_out[1:])])
        self.down_modules = nn.ModuleList([
            nn.ModuleList([block(i, o), block(o, o),
                           Downsample1d(o) if k < len(in_out) - 1 else nn.Identity()])
            for k, (i, o) in enumerate(in_out)])
        self.final_conv = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
                                        nn.Conv1d(down_dims[0], input_dim, 1))
        self.levels = len(down_dims)

    def forward(self, sample, timestep, global_cond):
        # sample (B, T, input_dim), timestep int / () / (B,), global_cond (B, global_cond_dim)
        if sample.shape[1] % (2 ** (self.levels - 1)):
            raise ValueError(f"the horizon {sample.shape[1]} must be divisible by {2 ** (self.levels - 1)}")
        t = torch.as_tensor(timestep, device=sample.device).reshape(-1).expand(sample.shape[0])
        cond = torch.cat([self.diffusion_step_encoder(t), global_cond], dim=-1)
        x, skips = sample.transpose(1, 2), []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for mid in self.mid_modules:
            x = mid(x, cond)
        for res1, res2, up in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(res2(res1(x, cond), cond))
        return self.final_conv(x).transpose(1, 2)


class DistanceHead(nn.Module):
    """DenseNetwork: d -> d/4 -> d/16 -> 1 with ReLUs (``network.{0,2,4}``)."""

    def __init__(self, d: int):
        super().__init__()
        self.network = nn.Sequential(nn.Linear(d, d // 4), nn.ReLU(), nn.Linear(d // 4, d // 16), nn.ReLU(),
                                     nn.Linear(d // 16, 1))

    def forward(self, x):
        return self.network(x)


#################################################################################
#                       DDPM (diffusers DDPMScheduler semantics)                #
#################################################################################

class DDPMSchedule:
    """K-step DDPM with squaredcos_cap_v2 betas, eps-prediction, x0 clipped to [-1, 1], fixed_small variance
    (diffusers 0.11 ``DDPMScheduler`` as NoMaD builds it; inference runs all K steps K-1..0)."""

    def __init__(self, num_train_timesteps: int = 10):
        k = num_train_timesteps
        alpha_bar = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
        self.betas = torch.tensor([min(1 - alpha_bar((i + 1) / k) / alpha_bar(i / k), 0.999) for i in range(k)],
                                  dtype=torch.float64)
        self.alphas_cumprod = torch.cumprod(1 - self.betas, 0)
        self.num_train_timesteps = k

    def add_noise(self, x0, noise, t):
        """q(x_t | x_0) for (B,) integer steps t."""
        ab = self.alphas_cumprod.to(x0.device)[t].to(x0.dtype).reshape(-1, *([1] * (x0.dim() - 1)))
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def step(self, eps, t: int, x, generator=None, noise=None):
        """x_t -> x_{t-1} given the model's eps at integer step t; ``noise`` (x's shape) is the step's draw,
        taken from ``generator`` when None (step 0 draws none)."""
        ab = float(self.alphas_cumprod[t])
        ab_prev = float(self.alphas_cumprod[t - 1]) if t > 0 else 1.0
        beta = float(self.betas[t])
        x0 = ((x - math.sqrt(1 - ab) * eps) / math.sqrt(ab)).clamp(-1, 1)
        mean = (math.sqrt(ab_prev) * beta / (1 - ab)) * x0 + (math.sqrt(1 - beta) * (1 - ab_prev) / (1 - ab)) * x
        if t == 0:
            return mean
        variance = max((1 - ab_prev) / (1 - ab) * beta, 1e-20)
        if noise is None:
            noise = torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
        return mean + math.sqrt(variance) * noise


#################################################################################
#                                   NoMaD                                       #
#################################################################################

class NoMaD(nn.Module):
    def __init__(self, preset: str = "tiny", **overrides):
        super().__init__()
        if preset not in PRESETS:
            raise ValueError(f"unknown NoMaD preset {preset!r}; choose one of {sorted(PRESETS)}")
        unknown = sorted(set(overrides) - set(PRESETS[preset]))
        if unknown:
            raise ValueError(f"unknown NoMaD config key(s) {unknown}; known: {sorted(PRESETS[preset])}")
        cfg = {**PRESETS[preset], **overrides, "preset": preset}
        self.config = cfg
        d = cfg["encoding_size"]
        self.vision_encoder = VisionEncoder(cfg)
        self.noise_pred_net = ConditionalUnet1D(2, d, cfg["step_embed_dim"], cfg["down_dims"], cfg["kernel_size"],
                                                cfg["n_groups"])
        self.dist_pred_net = DistanceHead(d)
        self.schedule = DDPMSchedule(cfg["num_diffusion_iters"])
        self.register_buffer("image_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("image_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def context_size(self) -> int:
        return self.config["context_size"]

    @property
    def len_traj_pred(self) -> int:
        return self.config["len_traj_pred"]

    def preprocess(self, images):
        """(..., 3, H, W) in [-1, 1] -> (..., 3, S, S) ImageNet-normalised at the preset's size S."""
        lead, size = images.shape[:-3], self.config["image_size"]
        x = images.reshape(-1, *images.shape[-3:]).float()
        if x.shape[-2:] != (size, size):
            x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
        x = ((x + 1) / 2 - self.image_mean) / self.image_std
        return x.reshape(*lead, 3, size, size)

    def encode(self, context_images, goal_image=None, goal_mask=None):
        """obs_cond (B, d) from context frames (B, C+1, 3, H, W) in [-1, 1], oldest first, and a goal
        image (B, 3, H, W) or None (explore: goal masked). ``goal_mask`` (B,) {0, 1} overrides per sample."""
        b, frames = context_images.shape[:2]
        if frames != self.context_size + 1:
            raise ValueError(f"NoMaD ({self.config['preset']}) takes {self.context_size + 1} context frames, "
                             f"got {frames}")
        obs = self.preprocess(context_images).flatten(1, 2)  # (B, 3(C+1), S, S)
        if goal_image is None:
            goal = torch.zeros_like(obs[:, :3])  # never seen: the masked goal token is ignored
            goal_mask = torch.ones(b, dtype=torch.long, device=obs.device)
        else:
            goal = self.preprocess(goal_image)
            goal_mask = torch.zeros(b, dtype=torch.long, device=obs.device) if goal_mask is None else goal_mask
        return self.vision_encoder(obs, goal, goal_mask.to(obs.device))

    @torch.no_grad()
    def distance(self, context_images, goal_image):
        """Predicted temporal distance (in frames) from the current observation to the goal: (B,)."""
        return self.dist_pred_net(self.encode(context_images, goal_image))[:, 0]

    @property
    def noise_shape(self) -> tuple[int, int, int]:
        """One sample's diffusion noises (K, T, 2): x_T, then the draws of steps K-1..1. A sample is a
        deterministic function of them: the policy's latent space, where CEM can search (nwm.planning.cem)."""
        return self.schedule.num_train_timesteps, self.len_traj_pred, 2

    @torch.no_grad()
    def sample_deltas(self, context_images, goal_image=None, n_samples: int = 8,
                      generator: torch.Generator | None = None, noise: torch.Tensor | None = None):
        """n action samples per context: (B, n, T, 2) normalised per-step deltas (dx, dy) in [-1, 1], the
        diffusion's output before NoMaD's ``get_action`` unnormalises and sums it (that step lives in
        :func:`nwm.planning.policy.deltas_to_waypoints`). Goal None: explore (goal masked).
        ``noise`` (B n, K, T, 2) (``noise_shape``) fixes every draw; None draws them from ``generator``."""
        cond = self.encode(context_images, goal_image).repeat_interleave(n_samples, 0)  # (B n, d)
        shape = (cond.shape[0], self.len_traj_pred, 2)
        if noise is not None and tuple(noise.shape) != (shape[0], *self.noise_shape):
            raise ValueError(f"noise must be {(shape[0], *self.noise_shape)}, got {tuple(noise.shape)}")
        draw = lambda i: (noise[:, i].to(cond) if noise is not None else
                          torch.randn(shape, generator=generator, dtype=cond.dtype, device=cond.device))
        x = draw(0)
        for i, t in enumerate(reversed(range(self.schedule.num_train_timesteps))):
            eps = self.noise_pred_net(x, t, cond)
            x = self.schedule.step(eps, t, x, noise=draw(i + 1) if t > 0 else None)
        return x.reshape(context_images.shape[0], n_samples, self.len_traj_pred, 2)
