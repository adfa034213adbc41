"""Autoencoders behind one SD-VAE-shaped interface: images in [-1, 1] <-> scaled latents.

- ``TinyAutoencoder``: a small convolutional autoencoder trained here for the embedded world
  (64x64x3 -> 4x16x16 by default), its latents scaled to unit variance by a measured ``scale_factor``.
- ``SDVAE``: diffusers' ``AutoencoderKL`` (``stabilityai/sd-vae-ft-ema`` layout) loaded from a local
  folder, as the official code uses it: posterior *sample* times 0.18215, decode clipped to [-1, 1].

Both expose ``encode``, ``decode``, ``scale_factor``, ``downsample`` and ``latent_channels``.
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

SD_VAE_SCALE = 0.18215


def _group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, channels // 4), channels, eps=1e-6)


class ResBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.body = nn.Sequential(
            _group_norm(channels), nn.SiLU(), nn.Conv2d(channels, channels, 3, padding=1),
            _group_norm(channels), nn.SiLU(), nn.Conv2d(channels, channels, 3, padding=1),
        )

    def forward(self, x):
        return x + self.body(x)


class TinyAutoencoder(nn.Module):
    """Conv encoder/decoder: each level halves the resolution; ``len(channels) - 1`` levels."""

    def __init__(self, image_size: int = 64, channels=(32, 64, 128), latent_channels: int = 4):
        super().__init__()
        self.image_size = image_size
        self.channels = tuple(channels)
        self.latent_channels = latent_channels
        self.downsample = 2 ** (len(channels) - 1)
        # Set from data after training so that latents have unit variance (like SD-VAE's 0.18215).
        self.register_buffer("scale", torch.ones(()))

        enc = [nn.Conv2d(3, channels[0], 3, padding=1), ResBlock(channels[0])]
        for c_in, c_out in zip(channels[:-1], channels[1:]):
            enc += [nn.Conv2d(c_in, c_out, 3, stride=2, padding=1), ResBlock(c_out)]
        enc += [_group_norm(channels[-1]), nn.SiLU(), nn.Conv2d(channels[-1], latent_channels, 1)]
        self.encoder = nn.Sequential(*enc)

        dec = [nn.Conv2d(latent_channels, channels[-1], 3, padding=1), ResBlock(channels[-1])]
        for c_in, c_out in zip(channels[::-1][:-1], channels[::-1][1:]):
            dec += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(c_in, c_out, 3, padding=1), ResBlock(c_out)]
        dec += [_group_norm(channels[0]), nn.SiLU(), nn.Conv2d(channels[0], 3, 3, padding=1)]
        self.decoder = nn.Sequential(*dec)

    @property
    def scale_factor(self) -> float:
        return float(self.scale)

    @property
    def latent_size(self) -> int:
        return self.image_size // self.downsample

    def encode_unscaled(self, images):
        return self.encoder(images)

    def decode_unscaled(self, z):
        return self.decoder(z)

    def encode(self, images):
        """(N, 3, H, W) in [-1, 1] -> (N, latent_channels, H/f, W/f), unit-variance latents."""
        return self.encoder(images) * self.scale

    def decode(self, latents):
        """Scaled latents -> images clipped to [-1, 1]."""
        return self.decoder(latents / self.scale).clamp(-1, 1)

    def config(self) -> dict:
        return {"kind": "tiny", "image_size": self.image_size, "channels": list(self.channels),
                "latent_channels": self.latent_channels}


class SDVAE(nn.Module):
    """The official SD-VAE through diffusers, from a local folder (no download is attempted)."""

    downsample = 8
    latent_channels = 4
    scale_factor = SD_VAE_SCALE

    def __init__(self, path, sample_posterior: bool = True):
        super().__init__()
        try:
            from diffusers.models import AutoencoderKL
        except ImportError as e:
            raise RuntimeError(f"The SD-VAE at {path} loads through diffusers, which is not installed: "
                               "pip install -e '.[official]'.") from e
        path = Path(path)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"No SD-VAE at {path}: expected a local copy of stabilityai/sd-vae-ft-ema "
                "(config.json and diffusion_pytorch_model.safetensors or .bin).")
        # low_cpu_mem_usage needs accelerate, which is no dependency: saying so spares diffusers' warning
        self.vae = AutoencoderKL.from_pretrained(str(path), local_files_only=True, low_cpu_mem_usage=False)
        self.path, self.sample_posterior = str(path), sample_posterior
        self.image_size = 224

    def encode(self, images, generator=None):
        """The posterior sample (official), drawn with ``generator``; by default with a fresh one seeded 0,
        so that the same frames always encode alike (a seeded replay reproduces its frames; the official
        code draws from the global RNG instead; the SD-VAE's posterior std is small either way)."""
        dist = self.vae.encode(images).latent_dist
        if not self.sample_posterior:
            return dist.mean * SD_VAE_SCALE
        if generator is None:
            generator = torch.Generator(device=images.device).manual_seed(0)
        return dist.sample(generator=generator) * SD_VAE_SCALE

    def decode(self, latents):
        return self.vae.decode(latents / SD_VAE_SCALE).sample.clamp(-1, 1)

    def config(self) -> dict:
        return {"kind": "sd-vae", "path": self.path, "image_size": self.image_size,
                "sample_posterior": self.sample_posterior}


def reconstruction_loss(recon, target):
    """MSE plus an L1 on image gradients, which keeps wall edges sharp at 64x64."""
    mse = F.mse_loss(recon, target)
    grad = lambda z: (z[..., 1:, :] - z[..., :-1, :], z[..., :, 1:] - z[..., :, :-1])
    (ry, rx), (ty, tx) = grad(recon), grad(target)
    return mse + 0.5 * (F.l1_loss(ry, ty) + F.l1_loss(rx, tx))


def build_autoencoder(config: dict) -> nn.Module:
    """An autoencoder from its plain-dict config (as stored in our checkpoints)."""
    kind = config.get("kind", "tiny")
    if kind == "tiny":
        return TinyAutoencoder(config.get("image_size", 64), tuple(config.get("channels", (32, 64, 128))),
                               config.get("latent_channels", 4))
    if kind == "sd-vae":
        return SDVAE(config["path"], config.get("sample_posterior", True))
    raise ValueError(f"unknown autoencoder kind {kind!r} (use 'tiny' or 'sd-vae')")
