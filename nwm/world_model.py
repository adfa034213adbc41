"""The world-model facade: what planners, the server and the CLI call; nobody else touches internals.

    wm = WorldModel.from_checkpoint("checkpoints/embedded-ti/world_model.pt")
    latents = wm.encode(images)                             # (N, ctx, C, h, w)
    out = wm.rollout(latents, steps, sampler=wm.sampler("ddim", 10), seed=0)   # steps: metric (N, T, 3)

Actions enter here as *metric* relative poses (dx forward, dy left in metres, dyaw in radians) and are
converted to the official normalised action by ``nwm.data.actions``, so callers never normalise.
Every candidate of a batch has its own noise generator derived from (seed, candidate index): a
candidate's frames do not depend on what else is in the batch.
"""
from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass
from pathlib import Path

import torch

from nwm import precision
from nwm.data import actions as A
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS, Sampler, default_timestep_spacing, model_sampler

FEEDBACK_MODES = ("latent", "decode")  # "decode" is the official decode -> re-encode
PRECISIONS = ("fp32", "bf16", "auto")
# "auto" times one denoiser forward in each precision per batch-size bucket (powers of two up to this; a
# larger batch follows the last bucket, where bf16 gains only grow, and timing it would cost seconds):
# bf16 is 1.3-2.6x faster than fp32 on a CPU with avx512_bf16 and 20-50x slower on one that emulates it
# (nwm.precision; bench/results/precision.json), so nothing is assumed.
AUTO_PRECISION_MAX_BUCKET = 16
# The two compiled parts (WorldModel.set_speed with compile): the denoiser's forward and the decoder.
GRAPH_PARTS = ("denoiser", "decoder")
# The parts this thread is warming up right now (WorldModel.warm_up): their calls build graphs here while every
# other thread's calls of the same batch size keep running eager until the graph is built.
_WARMING = threading.local()


@dataclass
class Rollout:
    latents: torch.Tensor     # (N, T, C, h, w) predicted latents, one per (composed) step
    poses: torch.Tensor       # (N, T, 3) metric poses of the predictions relative to the start pose
    seed: int
    context_noise: float = 0.0  # the std added to each fed-back frame (WorldModel.rollout)

    def head(self, n: int) -> "Rollout":
        """The first ``n`` rows."""
        return Rollout(self.latents[:n], self.poses[:n], self.seed, self.context_noise)

    @staticmethod
    def joined(rollouts: list["Rollout"]) -> "Rollout":
        """The rows of several rollouts, in order, as one (the first's seed and context noise)."""
        first = rollouts[0]
        return Rollout(torch.cat([r.latents for r in rollouts]), torch.cat([r.poses for r in rollouts]), first.seed,
                       first.context_noise)

    def frames(self, wm: "WorldModel") -> torch.Tensor:
        """Decoded frames (N, T, 3, H, W) in [-1, 1]."""
        n, t = self.latents.shape[:2]
        return wm.decode(self.latents.flatten(0, 1)).unflatten(0, (n, t))


class WorldModel:
    def __init__(self, cdit, autoencoder, *, metric_waypoint_spacing: float = 0.25,
                 diffusion_kwargs: dict | None = None, device=None, precision: str = "fp32",
                 compile: bool = False, use_actions: bool = True, max_time_shift: int = 64,
                 rollout_context_noise: float = 0.0, name: str = "model"):
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.cdit = cdit.eval().to(self.device)
        self.autoencoder = autoencoder.eval().to(self.device)
        self.context_size = cdit.context_size
        self.spacing = float(metric_waypoint_spacing)
        self.diffusion_kwargs = tuple(sorted((diffusion_kwargs or {}).items()))
        self.set_speed(precision=precision, compile=compile)
        self.use_actions = use_actions  # False for a model trained on unlabeled video (time shift only)
        self.max_time_shift = int(max_time_shift)  # frames; the official recipe trains on -64..64
        self.rollout_context_noise = float(rollout_context_noise)  # see rollout(context_noise=...)
        self.name = name

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_checkpoint(cls, path, *, autoencoder=None, device=None, **kwargs) -> "WorldModel":
        """Load one of our checkpoints (config inside); an official one loads with ``nwm.official``."""
        from nwm.checkpoints import (CheckpointConfig, CheckpointError, load_autoencoder, load_checkpoint, load_into,
                                     model_state_dict)
        from nwm.models.autoencoder import build_autoencoder
        from nwm.models.cdit import CDiT_models
        ckpt = load_checkpoint(path)
        if "config" not in ckpt and ("ema" in ckpt or "model" in ckpt):
            raise CheckpointError(f"{path} has no config of this project's: an official facebook/nwm checkpoint "
                                  "loads with --official PATH --sd-vae DIR [--official-model SIZE].")
        config = CheckpointConfig.read(ckpt.get("config") or {})
        if config.model not in CDiT_models:
            raise CheckpointError(f"unknown model {config.model!r}; known: {sorted(CDiT_models)}")
        cdit = CDiT_models[config.model](context_size=config.context_size, input_size=config.latent_size,
                                         in_channels=config.latent_channels,
                                         context_noise_embedding=config.context_noise_embedding)
        load_into(cdit, model_state_dict(ckpt, use_ema=True), "CDiT")
        if autoencoder is None:
            ae_conf = config.autoencoder
            if ae_conf is None:
                raise CheckpointError(f"{path} names no autoencoder; pass one.")
            if ae_conf.get("kind", "tiny") != "tiny":
                autoencoder = build_autoencoder(ae_conf)
            else:
                ae_path = Path(ae_conf.get("path", path))
                if not ae_path.is_absolute():  # shipped files name their autoencoder beside them
                    ae_path = Path(path).parent / ae_path
                autoencoder, _ = load_autoencoder(ae_path)
        return cls(cdit, autoencoder, metric_waypoint_spacing=config.metric_waypoint_spacing,
                   diffusion_kwargs=config.diffusion, device=device, use_actions=config.use_actions,
                   max_time_shift=config.max_time_shift, rollout_context_noise=config.rollout_context_noise,
                   name=kwargs.pop("name", config.model), **kwargs)

    @classmethod
    def from_shipped(cls, name: str | None = None, *, device=None, manifest=None, **kwargs) -> "WorldModel":
        """A model shipped under ``checkpoints/`` by its manifest name (default: the manifest's default)."""
        from nwm.checkpoints import MANIFEST, default_shipped, resolve_shipped
        manifest = Path(manifest or MANIFEST)
        entry = resolve_shipped(name or default_shipped(manifest), manifest)
        # The shipped world model names its autoencoder file beside it.
        return cls.from_checkpoint(entry["components"]["world_model"]["path"], device=device, name=entry["name"],
                                   **kwargs)

    def sampler(self, kind: str = DEFAULT_SAMPLER_KIND, steps: int = DEFAULT_SAMPLER_STEPS, eta: float = 0.0,
                timestep_spacing: str | None = None) -> Sampler:
        """A sampler that interprets this model's output as it was trained; ``timestep_spacing`` None takes
        this model's default (:attr:`default_timestep_spacing`)."""
        return model_sampler(dict(self.diffusion_kwargs), kind, steps, eta, timestep_spacing)

    @property
    def default_timestep_spacing(self) -> str:
        return default_timestep_spacing(bool(dict(self.diffusion_kwargs).get("predict_v", False)))

    def set_speed(self, *, precision: str = "fp32", compile: bool = False,
                  bf16_by_bucket: dict | None = None) -> "WorldModel":
        """Choose the fast-path levers (bench/results/levers.json): ``precision`` fp32 | bf16 | auto, and
        ``compile`` the denoiser and the decoder (one graph per batch size; see :meth:`warm_up`).
        ``bf16_by_bucket``: choices of "auto" already made on this machine (:meth:`precision_choices`), taken
        instead of timing those buckets again (a server start reuses its last start's, and so its graphs)."""
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.precision, self.compiled = precision, bool(compile)
        self._bf16_by_bucket: dict[int, bool] = {int(b): bool(v) for b, v in (bf16_by_bucket or {}).items()}
        # part -> batch sizes with a graph; None: a graph for every batch size met (see warm_up)
        self._graph_batches: dict[str, set[int]] | None = None
        self._forward = (self._compile(self.cdit.forward_with_context, "denoiser") if compile
                         else self.cdit.forward_with_context)
        self._decode = self._compile(self.autoencoder.decode, "decoder") if compile else self.autoencoder.decode
        return self

    def _compile(self, fn, part: str):
        """torch.compile, one graph per batch size. On CPU with frozen weights (inductor folds them into
        constants, so bf16 weights are packed once, not per call); on CUDA with CUDA graphs."""
        import torch._dynamo
        # A planner meets many batch sizes (1, 16, 32, 120, 360, ...): allow a graph for each.
        torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 32)
        if self.device.type == "cuda":
            compiled = torch.compile(fn, dynamic=False, mode="reduce-overhead")
        else:
            compiled = torch.compile(fn, dynamic=False, options={"freezing": True})

        def run(x, *args):
            graphs = self._graph_batches
            if (graphs is not None and x.shape[0] not in graphs[part]
                    and part not in getattr(_WARMING, "parts", ())):
                return fn(x, *args)   # no graph for this batch size: eager, rather than compiling one now
            return compiled(x, *args)
        return run

    def graph_batches(self) -> dict[str, list[int]] | None:
        """The batch sizes each compiled part has a graph for (``{"denoiser": [1], "decoder": []}``): a warmed
        model runs every other size eager. None when not compiled, or compiling every size it meets."""
        graphs = self._graph_batches
        if not self.compiled or graphs is None:
            return None
        return {part: sorted(graphs[part]) for part in GRAPH_PARTS}

    def uses_bf16(self, batch: int) -> bool:
        if self.precision != "auto":
            return self.precision == "bf16"
        bucket = min(1 << (max(int(batch), 1) - 1).bit_length(), AUTO_PRECISION_MAX_BUCKET)
        if bucket not in self._bf16_by_bucket:
            self._bf16_by_bucket[bucket] = self._bf16_measures_faster(bucket)
        return self._bf16_by_bucket[bucket]

    def precision_choices(self) -> dict:
        """What "auto" chose so far, per batch-size bucket, and the op-level probe behind it."""
        return {"precision": self.precision, "probe": precision.probe(self.device.type).as_json(),
                "bf16_by_batch_bucket": {str(b): v for b, v in sorted(self._bf16_by_bucket.items())}}

    @torch.no_grad()
    def _bf16_measures_faster(self, batch: int) -> bool:
        """One eager denoiser forward at ``batch`` in fp32 and in bf16 (skipped where the op-level probe
        already rules bf16 out), best of 3 after a warm-up. Eager bf16 re-casts weights per call, so a compiled
        model only gains."""
        if not precision.probe(self.device.type).worth_timing:
            return False
        c, h = self.cdit.in_channels, self.cdit.input_size
        x, t = torch.zeros(batch, c, h, h, device=self.device), torch.zeros(batch, dtype=torch.long, device=self.device)
        y = torch.zeros(batch, 3, device=self.device) if self.use_actions else None
        rel_t = torch.zeros(batch, device=self.device)
        tokens = self.cdit.embed_context(torch.zeros(batch, self.context_size, c, h, h, device=self.device))
        forward = lambda: self.cdit.forward_with_context(x, t, y, tokens, rel_t)
        return precision.speedup(forward, self.device.type, repeats=3) >= precision.CHOOSE_SPEEDUP

    def _autocast(self, batch: int):
        if not self.uses_bf16(batch):
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=torch.bfloat16)

    @torch.no_grad()
    def warm_up(self, batch_sizes=(1,), sampler: Sampler | None = None, on_batch=None, only: bool = False,
                parts=GRAPH_PARTS) -> dict:
        """Run one prediction per batch size so that compilation, weight packing and allocation happen
        now rather than on a user's first click. Returns seconds per batch size; ``on_batch(n, seconds)``
        is told as each one finishes (the server's start-up progress). ``only``: a compiled model keeps graphs
        for these batch sizes alone and runs any other eager (a graph costs 10-45 s to build on a 2-core CPU,
        which a click must not wait for; eager is 1.2-1.3x slower there: docs/performance.md). ``parts``: with
        ``only``, which of the denoiser and the decoder build their graphs now (``()``: an eager prediction
        alone); a part not named keeps running these sizes eager. A size's graph is used by other threads only
        once this call has built it, so a warm-up may run in a thread of its own while another thread predicts
        with the model (eager until then)."""
        import time
        parts = tuple(parts)
        if not set(parts) <= set(GRAPH_PARTS):
            raise ValueError(f"parts must be among {GRAPH_PARTS}, got {parts!r}")
        sampler = sampler or self.sampler("ddim", 2)
        c, h = self.cdit.in_channels, self.cdit.input_size
        if only and self.compiled and self._graph_batches is None:
            self._graph_batches = {part: set() for part in GRAPH_PARTS}
        seconds = {}
        _WARMING.parts = parts if only and self.compiled else ()
        try:
            for n in batch_sizes:
                t0 = time.perf_counter()
                context = torch.zeros(n, self.context_size, c, h, h, device=self.device)
                self.decode(self.predict(context, torch.zeros(n, 3), 1, sampler, seed=0))
                seconds[int(n)] = round(time.perf_counter() - t0, 3)
                if only and self.compiled:   # built: every thread's calls of this size take the graph now
                    self._graph_batches = {part: graphs | ({int(n)} if part in parts else set())
                                           for part, graphs in self._graph_batches.items()}
                if on_batch is not None:
                    on_batch(int(n), seconds[int(n)])
        finally:
            _WARMING.parts = ()
        return seconds

    # ------------------------------------------------------------------ latents

    @torch.no_grad()
    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Images (..., 3, H, W) in [-1, 1] -> latents (..., C, h, w)."""
        lead, flat = images.shape[:-3], images.reshape(-1, *images.shape[-3:]).to(self.device)
        with self._autocast(flat.shape[0]):
            z = self.autoencoder.encode(flat)
        return z.float().reshape(*lead, *z.shape[1:])

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Latents (..., C, h, w) -> images (..., 3, H, W) in [-1, 1]."""
        lead, flat = latents.shape[:-3], latents.reshape(-1, *latents.shape[-3:]).to(self.device)
        with self._autocast(flat.shape[0]):
            x = self._decode(flat)
        return x.float().reshape(*lead, *x.shape[1:])

    # ------------------------------------------------------------------ prediction

    def _generators(self, seed: int, n: int) -> list[torch.Generator]:
        gens = []
        for i in range(n):
            g = torch.Generator(device=self.device)
            g.manual_seed((int(seed) * 1_000_003 + i) % (2 ** 63))
            gens.append(g)
        return gens

    @staticmethod
    def _noise(gens, shape, device):
        return torch.stack([torch.randn(shape, generator=g, device=device) for g in gens])

    @torch.no_grad()
    def predict(self, context: torch.Tensor, deltas: torch.Tensor, k, sampler: Sampler | None = None,
                seed: int = 0, generators=None, callback=None, context_noise=None) -> torch.Tensor:
        """One-shot prediction: context latents (N, ctx, C, h, w), metric relative poses of the targets
        (N, 3) w.r.t. the last context pose, time shifts k (frames; int or (N,)) -> latents (N, C, h, w).
        ``context_noise`` (N, ctx): the std of the noise already in each context frame (None: clean)."""
        sampler = sampler or self.sampler()
        n = context.shape[0]
        context = context.to(self.device)
        gens = generators or self._generators(seed, n)
        y = A.metric_to_action(deltas.to(self.device, torch.float32), self.spacing) if self.use_actions else None
        k = torch.as_tensor(k, dtype=torch.float32, device=self.device).expand(n)
        rel_t = A.relative_time(k)
        shape = context.shape[2:]
        with self._autocast(n):
            tokens = self.cdit.embed_context(context, context_noise)  # shared by every denoising step
        denoise = lambda x, t: self._denoise(x, t, y, tokens, rel_t)
        x_T = self._noise(gens, shape, self.device)
        noise = lambda: self._noise(gens, shape, self.device)
        return sampler.sample(denoise, x_T, noise, callback=callback)

    def _denoise(self, x, t, y, tokens, rel_t):
        with self._autocast(x.shape[0]):
            return self._forward(x, t, y, tokens, rel_t).float()

    @torch.no_grad()
    def rollout(self, context: torch.Tensor, steps: torch.Tensor, sampler: Sampler | None = None, *,
                seed: int = 0, time_skip: int = 1, block: int = 1, feedback: str = "latent",
                context_noise: float | None = None, on_step=None, on_denoise=None) -> Rollout:
        """Autoregressive rollout. ``context`` latents (N, ctx, C, h, w); ``steps`` metric per-frame relative
        poses (N, T, 3), each w.r.t. the previous pose. With ``time_skip`` s, every s steps are composed
        (Eq. 2) into one prediction at k = s. With ``block`` b, each hop predicts its next b predictions in
        one batched call from one window (one-shot, at k = s, 2s, ..., bs) and only then feeds them back:
        b times fewer hops through the model's own frames, so less compounded error (b s must stay within
        the time shifts the model was trained on). With ``context_noise`` s > 0 (default: the model's
        ``rollout_context_noise``; only for a model trained with context-noise levels) every fed-back
        frame gets Gaussian noise of std s and is marked so: the model trusts its own frames less, as it
        learnt to trust noised ones. ``on_step(i, latents)`` is called after each prediction, ``on_denoise(i,
        done, total)`` after each of its denoising steps (what a slow model has to show within one prediction)."""
        if feedback not in FEEDBACK_MODES:
            raise ValueError(f"feedback must be one of {FEEDBACK_MODES}, got {feedback!r}")
        sampler = sampler or self.sampler()
        steps = steps.to(self.device, torch.float32)
        if time_skip > 1:
            steps = A.step_actions_to_time_skip(steps, time_skip)
        n, t_steps = steps.shape[:2]
        if block < 1 or t_steps % block:
            raise ValueError(f"block {block} must divide the number of predictions {t_steps}")
        noise_std = self.rollout_context_noise if context_noise is None else float(context_noise)
        if noise_std > 0 and self.cdit.context_noise_embedder is None:
            raise ValueError("context_noise needs a model trained with context-noise levels")
        gens = self._generators(seed, n)
        block_gens = [g for g in gens for _ in range(block)]  # each candidate draws its block's noise in turn
        k = (torch.arange(1, block + 1, device=self.device) * time_skip).repeat(n)  # (N*b,)
        origin = torch.zeros(n, 3, device=self.device)
        window = context.to(self.device)
        # (N, ctx) std of each window frame's noise, the true frames clean; None: no frame is ever noised
        window_std = torch.zeros(window.shape[:2], device=self.device) if noise_std > 0 else None
        latents = []
        for hop in range(0, t_steps, block):
            deltas = A.integrate(origin, steps[:, hop:hop + block])  # (N, b, 3) w.r.t. the window's last pose
            hop_std = None if window_std is None else window_std.repeat_interleave(block, 0)
            denoised = None if on_denoise is None else \
                (lambda i, out, hop=hop: on_denoise(hop, sampler.steps - i, sampler.steps))   # i counts down
            z = self.predict(window.repeat_interleave(block, 0), deltas.flatten(0, 1), k, sampler,
                             generators=block_gens, callback=denoised,
                             context_noise=hop_std).unflatten(0, (n, block))  # (N, b, C, h, w)
            for j in range(block):
                latents.append(z[:, j])
                if on_step is not None:
                    on_step(hop + j, z[:, j])
            nxt = z if feedback == "latent" else self.encode(self.decode(z))
            if window_std is not None:
                nxt = nxt + noise_std * self._noise(gens, nxt.shape[1:], self.device)
                window_std = torch.cat([window_std, torch.full((n, block), noise_std, device=self.device)],
                                       1)[:, -self.context_size:]
            window = torch.cat([window, nxt], dim=1)[:, -self.context_size:]
        poses = A.integrate(origin, steps)
        return Rollout(torch.stack(latents, 1), poses, seed, noise_std)
