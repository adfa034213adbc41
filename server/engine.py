"""What the model worker computes: rollouts (with truth and the hallucination meter) and live-drive
steps. Everything here runs inside the worker thread that owns the model (``server.jobs``). In a world, the truth
and the drive stand where the robot really gets to (``paths.walk``: stopped or slid by walls)."""
from __future__ import annotations

import base64
import hashlib
import json
import secrets
import time
from dataclasses import asdict, dataclass, field
from typing import Optional

import cv2
import numpy as np
import torch

from nwm.data import actions as A
from nwm.data import transforms as T
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS
from nwm.worlds import FPS
from server import meter, paths
from server import responses as R
from server.cache import BoundedCache
from server.errors import ExplorerError
from server.model_host import WarmUpProgress
from server.meter import MeterReading
from server.model_speed import ModelSpeed
from server.schemas import SamplerSettings, Source
from server.sources import SourceFrames, frames_of

MAX_UPLOADS = 32
MAX_KEPT_MODELS = 2  # besides the hosted one: an A/B partner and the model switched away from
# A prediction slower than this reports its denoising steps as it goes (an official-size model on a CPU: seconds a
# frame); faster ones report each frame only, as before.
DENOISE_PROGRESS_S = 0.25
# A drive step slower than this is not driving but waiting for frames: on a 2-core CPU a step of the official CDiT-B/2
# takes 3-6 s and of XL/2 9-21 s, the SD-VAE's decode alone 1.6-3.9 s (bench/results/official.json).
LIVE_STEP_S = 2.0


@dataclass(frozen=True)
class DriveEstimate:
    """What live drive can deliver with a model at a sampler's steps: seconds a step, whether that is live, and
    the sentence the page shows."""
    step_estimate_s: float
    live: bool
    note: str

    @classmethod
    def of(cls, seconds: float, model: str, sampler: str, steps: int) -> "DriveEstimate":
        what = f"about {seconds:.1f} s a step with {model} at {sampler} {steps}"
        if seconds <= LIVE_STEP_S:
            return cls(seconds, True, f"Live: {what}.")
        return cls(seconds, False, f"Not live: {what} on this machine (over {LIVE_STEP_S:g} s), so each key press "
                                   "waits for its frame; fewer denoising steps, a smaller model or a GPU make it faster.")


def png_bytes(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def diff_image(pred: np.ndarray, truth: np.ndarray, gain: float = 2.0) -> np.ndarray:
    d = np.abs(pred.astype(np.int16) - truth.astype(np.int16)).astype(np.float32) * gain
    return np.clip(d, 0, 255).astype(np.uint8)


SPREAD_FULL_SCALE = 64.0  # a per-pixel std (0-255 levels) drawn at the top of the colour scale


def spread_image(samples: np.ndarray) -> np.ndarray:
    """A heat map (H, W, 3 uint8, inferno) of the per-pixel spread of N samples (N, H, W, 3) of one frame: a
    hallucination signal that needs no truth (where the samples disagree, the model is guessing), on one fixed
    scale so that frames and rollouts compare."""
    import cv2
    std = samples.astype(np.float32).std(0).mean(-1)
    level = np.clip(std / SPREAD_FULL_SCALE * 255, 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(level, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)


def image_metrics(pred: np.ndarray, truth: np.ndarray) -> tuple[list[float], list[float]]:
    """PSNR [dB] and SSIM per frame of uint8 (T, H, W, 3) pairs (nwm.metrics.image)."""
    from nwm.metrics.image import capped_psnr, ssim
    p, t = T.images_to_tensor(pred), T.images_to_tensor(truth)
    ps = capped_psnr(p, t)
    return [round(float(v), 3) for v in ps], [round(float(v), 4) for v in ssim(p, t)]


@dataclass
class RolloutSpec:
    """Everything that decides a rollout's frames (its cache key)."""
    model: str
    source: Source
    start: list                  # (3,)
    steps: list                  # (T, 3) metric per-step relative poses
    sampler: str = DEFAULT_SAMPLER_KIND
    sampler_steps: int = DEFAULT_SAMPLER_STEPS
    timestep_spacing: Optional[str] = None  # None: the model's default (the result records which it took)
    time_skip: int = 1
    block: int = 1
    feedback: str = "latent"
    samples: int = 1
    seed: int = 0

    def key(self) -> str:
        canon = json.dumps({**self.__dict__, "source": self.source.model_dump()}, sort_keys=True, separators=(",", ":"),
                           default=lambda o: round(float(o), 9))
        return hashlib.sha256(canon.encode()).hexdigest()[:32]


@dataclass
class DriveState:
    """A live drive: the latent window the next step predicts from, and where it stands."""
    latents: torch.Tensor
    pose: np.ndarray
    frames: SourceFrames
    context: np.ndarray          # (ctx, H, W, 3): what the drive started from
    t: int = 0
    collisions: int = 0          # steps that bumped a wall since the drive started
    seed: Optional[int] = None   # the fresh seed of a drive whose settings name none
    last: Optional["DriveFrame"] = None


@dataclass
class DriveFrame:
    """One live-drive step: the imagined frame (and the truth there), the pose it reached, the motion it made
    (``metric``, what the model was given), whether it bumped a wall; the explorer adds the round trip and the seed."""
    frame: np.ndarray
    truth: Optional[np.ndarray]
    frame_png: bytes
    truth_png: Optional[bytes]
    pose: list
    t: int
    metrics: dict
    action: list
    metric: list
    collided: bool
    collisions: int
    seconds: float               # the world time the step took: k frames at FPS
    max_move_m: float            # the longest move k frames allow at the world's speed
    capped: bool                 # the asked move was longer and was cut to max_move_m
    compute_ms: float
    off_support: bool = False    # a dataset with no map: no frame was recorded near the pose (server.datasets)
    latency_ms: Optional[float] = None
    seed: Optional[int] = None


@dataclass
class RolloutResult:
    id: str
    spec: RolloutSpec
    pred: np.ndarray             # (N, P, H, W, 3) uint8
    truth: Optional[np.ndarray]  # (P, H, W, 3) or None
    context: np.ndarray          # (ctx, H, W, 3)
    poses: np.ndarray            # (P, 3) world poses of the predictions
    step_poses: np.ndarray       # (T, 3) world poses after every step
    pred_steps: np.ndarray       # (P, 3) metric relative pose of each prediction (composed over time skip)
    timestep_spacing: str        # the sampler's, resolved (a saved session replays with it)
    psnr: list = field(default_factory=list)
    ssim: list = field(default_factory=list)
    spread: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    warning: Optional[str] = None
    truth_info: dict = field(default_factory=dict)   # {"kind": "oracle" | "nearest_recorded" | "recorded", ...}
    meter: Optional[MeterReading] = None             # with samples > 1: the hallucination meter (server.meter)
    png: dict = field(default_factory=dict)   # (kind, sample, i) -> bytes, cached encodings
    created: float = field(default_factory=time.time)

    @property
    def n_pred(self) -> int:
        return int(self.pred.shape[1])

    def image(self, kind: str, i: int, sample: int = 0) -> np.ndarray:
        if kind == "pred":
            return self.pred[sample, i]
        if kind == "context":
            return self.context[i]
        if kind == "spread" and self.pred.shape[0] > 1:
            return spread_image(self.pred[:, i])
        if kind == "overlay" and self.pred.shape[0] > 1:   # the spread's heat map over the frame shown
            return (0.5 * self.pred[sample, i] + 0.5 * spread_image(self.pred[:, i])).astype(np.uint8)
        if self.truth is None:
            raise KeyError(kind)
        if kind == "truth":
            return self.truth[i]
        if kind == "diff":
            return diff_image(self.pred[sample, i], self.truth[i])
        raise KeyError(kind)

    def image_png(self, kind: str, i: int, sample: int = 0) -> bytes:
        key = (kind, sample, i)
        if key not in self.png:
            self.png[key] = png_bytes(self.image(kind, i, sample))
        return self.png[key]

    def frames_digest(self) -> str:
        return hashlib.sha256(np.ascontiguousarray(self.pred).tobytes()).hexdigest()

    def to_response(self, base: str = "/api/rollouts", inline: bool = False) -> R.Rollout:
        """The result as the API answers it, its frames as URLs of their PNGs; ``inline``: the first sample's
        frames (imagined, context, spread, truth, difference) as PNG data URIs instead, so that a page gets them in
        this one response (every other sample's stay URLs: there may be 64 of them)."""
        n, p = self.pred.shape[:2]
        url = lambda kind, i, s=0: f"{base}/{self.id}/images/{kind}/{i}.png" + (f"?sample={s}" if s else "")
        frame = (lambda kind, i: "data:image/png;base64," + base64.b64encode(self.image_png(kind, i)).decode()) \
            if inline else url
        images = R.RolloutImages(pred=[frame("pred", i) for i in range(p)],
                                 context=[frame("context", i) for i in range(len(self.context))])
        if n > 1:
            images.samples = [[url("pred", i, s) for i in range(p)] for s in range(n)]
            images.spread = [frame("spread", i) for i in range(p)]
            images.overlay = [frame("overlay", i) for i in range(p)]
        if self.truth is not None:
            images.truth = [frame("truth", i) for i in range(p)]
            images.diff = [frame("diff", i) for i in range(p)]
        spacing = self.timing.get("spacing", 0.25)
        spec = self.spec
        truth = self.truth_info or {"kind": "oracle" if self.truth is not None else "none"}
        return R.Rollout(
            id=self.id, seed=spec.seed, model=spec.model, source=spec.source.to_json(),
            start=list(map(float, spec.start)), n_steps=len(spec.steps), n_predictions=p, samples=n,
            time_skip=spec.time_skip,
            settings=SamplerSettings(sampler=spec.sampler, steps=spec.sampler_steps,
                                     timestep_spacing=self.timestep_spacing, time_skip=spec.time_skip,
                                     block=spec.block, feedback=spec.feedback, samples=spec.samples, seed=spec.seed),
            poses=np.round(self.poses, 5).tolist(), step_poses=np.round(self.step_poses, 5).tolist(),
            actions=[R.StepAction(metric=np.round(d, 5).tolist(),
                                  action=np.round(paths.model_actions(d, spacing), 5).tolist(),
                                  dyaw_deg=round(float(np.degrees(d[2])), 3)) for d in self.pred_steps],
            step_actions=np.round(np.asarray(spec.steps), 5).tolist(),
            metrics=R.RolloutMetrics(psnr=self.psnr, ssim=self.ssim, spread=self.spread),
            images=images, timing=R.RolloutTiming(**self.timing), warning=self.warning,
            truth=R.RolloutTruth(**truth), meter=self.meter.to_json() if self.meter else None,
            frames_sha256=self.frames_digest())

    def to_json(self, base: str = "/api/rollouts", inline: bool = False) -> dict:
        """:meth:`to_response` as JSON, without the fields this rollout has no value for (as the API sends it)."""
        return self.to_response(base, inline).model_dump(mode="json", exclude_unset=True)


class Engine:
    """Owns the model (loaded in the worker thread), the uploads and the results."""

    def __init__(self, settings):
        self.settings = settings
        self.wm = None
        self.card: dict = {}
        self.results: BoundedCache[str, RolloutResult] = BoundedCache(settings.result_cache)
        self.uploads: BoundedCache[str, np.ndarray] = BoundedCache(MAX_UPLOADS)
        # the cost model, measured at load: one denoiser forward and one frame's decode, at batch 1
        self.forward_ms: float = 0.0
        self.decode_ms: float = 0.0
        self.warm_up = WarmUpProgress()  # the start-up's warm-up as it runs (readiness reads it)
        self.switching: Optional[tuple[str, float]] = None   # (the model being switched to, since when: monotonic)
        self.speed = ModelSpeed(settings, self.warm_up)   # the levers, and the graphs built after ready
        from server.datasets import DatasetHost
        self.datasets = DatasetHost(getattr(settings, "datasets", None))
        # other loaded models (A/B, switch back): name -> (wm, card)
        self.extra: BoundedCache[str, tuple] = BoundedCache(MAX_KEPT_MODELS)

    # ------------------------------------------------------------------ model
    def load(self, name: str | None = None) -> None:
        from server.model_host import load_named, load_world_model
        if self.wm is not None and self.card.get("name"):
            self._keep(self.card["name"], self.wm, self.card)
        kept = self.extra.pop(name) if name else None
        if kept is not None:
            wm, card = kept
        else:
            wm, card = load_named(name) if name else load_world_model(self.settings)
        self.wm, self.card = wm, card
        self.speed.warm_up(wm, card)
        self._measure_forward()
        self.card["default_timestep_spacing"] = wm.default_timestep_spacing   # what a request without one gets
        self.card["meter"] = meter.card_entry(card.get("name", ""))   # the hallucination meter's calibration
        self.speed.build_rest(wm, card, hosted=lambda: self.wm, built_batch=self._built)

    def _built(self, batch: int) -> None:
        """A graph built after ready (ModelSpeed.build_rest): at batch 1 the cost model is measured again."""
        if batch == 1:
            self._measure_forward()

    def _keep(self, name: str, wm, card: dict) -> None:
        self.extra.put(name, (wm, card))

    def loaded_names(self) -> list[str]:
        return [n for n in ([self.card.get("name")] + self.extra.keys()) if n]

    def model_for(self, name: str | None):
        """The model named ``name`` (the hosted one, a kept one, or loaded now and kept): runs in the worker."""
        if not name or name == self.card.get("name"):
            return self.wm
        kept = self.extra.get(name)
        if kept is None:
            from server.model_host import load_named
            kept = load_named(name)
            self.speed.apply(kept[0])  # A/B on equal terms
            self._keep(name, *kept)
        return kept[0]

    def _measure_forward(self) -> None:
        """ms per denoiser forward at batch 1 (DDIM 4, one call) and per decoded frame: the unit costs of the
        estimates, on the card (a 6 M CDiT's forward is tens of ms; an official one's, with the SD-VAE's decode,
        seconds)."""
        wm = self.wm
        c, h = wm.cdit.in_channels, wm.cdit.input_size
        ctx = torch.zeros(1, wm.context_size, c, h, h, device=wm.device)
        with torch.no_grad():  # batch 1 was warmed up just before
            t0 = time.perf_counter()
            z = wm.predict(ctx, torch.zeros(1, 3), 1, wm.sampler("ddim", 4), seed=0)
            t1 = time.perf_counter()
            wm.decode(z)
        self.forward_ms = (t1 - t0) * 1000 / 4
        self.decode_ms = (time.perf_counter() - t1) * 1000
        self.card["forward_ms_batch1"] = round(self.forward_ms, 3)
        self.card["decode_ms_batch1"] = round(self.decode_ms, 3)
        default = self.drive_estimate(self.settings.default_sampler, self.settings.default_sampler_steps)
        self.card["drive"] = asdict(default)   # at the server's default steps; a drive's start says it at its own

    def drive_estimate(self, sampler: str, steps: int) -> DriveEstimate:
        """What live drive delivers with the hosted model at ``sampler`` ``steps``, from its measured costs."""
        return DriveEstimate.of(self.cost_s(1, steps, 1), self.card.get("name", "the model"), sampler, steps)

    @property
    def image_size(self) -> int:
        from server.model_host import image_size_of
        return image_size_of(self.wm) if self.wm is not None else 64

    @property
    def spacing(self) -> float:
        return self.wm.spacing if self.wm is not None else 0.25

    @property
    def context_size(self) -> int:
        return self.wm.context_size if self.wm is not None else 4

    def cost_s(self, predictions: int, sampler_steps: int, samples: int, block: int = 1,
               decoded: Optional[int] = None) -> float:
        """Estimated seconds: forward passes x measured ms per forward (batching helps a little), and the
        ``decoded`` frames (default: every sample of every prediction, as a rollout shows them) x measured ms per
        decode. A block of b predictions is one batched hop of b x samples."""
        per = max(self.forward_ms, 0.5) / 1000
        hops = -(-predictions // block)
        batch_factor = (samples * block) ** 0.85
        decoded = predictions * samples if decoded is None else decoded
        return round(hops * sampler_steps * per * batch_factor + decoded * self.decode_ms / 1000
                     + 0.01 * predictions, 3)

    # ------------------------------------------------------------------ uploads
    def add_upload(self, image: np.ndarray) -> str:
        uid = "up-" + secrets.token_hex(6)
        self.uploads.put(uid, image)
        return uid

    def frames_of(self, source: Source) -> SourceFrames:
        return frames_of(source, self.datasets, self.uploads)

    def context_images(self, frames: SourceFrames, start, wm=None) -> np.ndarray:
        """The context frames of ``frames`` at ``start``, as ``wm`` (default: the hosted model) takes them."""
        from server.model_host import image_size_of
        wm = wm or self.wm
        return frames.context(start, wm.context_size, image_size_of(wm), wm.spacing)

    # ------------------------------------------------------------------ rollout
    def rollout(self, ctx, spec: RolloutSpec) -> RolloutResult:
        from server.model_host import image_size_of
        wm = self.model_for(spec.model)
        size = image_size_of(wm)
        t_start = time.perf_counter()
        steps = np.asarray(spec.steps, np.float64).reshape(-1, 3)
        if len(steps) % spec.time_skip:
            raise ExplorerError(422, f"time skip {spec.time_skip} must divide the number of steps {len(steps)}")
        start = np.asarray(spec.start, np.float64)
        frames_src = self.frames_of(spec.source)
        context = self.context_images(frames_src, start, wm)
        n = spec.samples
        lat = wm.encode(T.images_to_tensor(context))[None].expand(n, -1, -1, -1, -1).contiguous()
        steps_t = torch.as_tensor(steps, dtype=torch.float32)[None].expand(n, -1, -1).contiguous()
        sampler = wm.sampler(spec.sampler, spec.sampler_steps, timestep_spacing=spec.timestep_spacing)
        n_pred = len(steps) // spec.time_skip
        frames: list[np.ndarray] = [None] * n_pred
        step_ms: list[float] = []
        last = [time.perf_counter()]

        def on_step(i, z):
            frames[i] = T.tensor_to_images(wm.decode(z))          # (N, H, W, 3)
            now = time.perf_counter()
            step_ms.append(round((now - last[0]) * 1000, 2))
            last[0] = now
            ctx.progress(i + 1, n_pred, f"step {i + 1}/{n_pred}", step=i)

        def on_denoise(i, done, total):
            if time.perf_counter() - last[0] >= DENOISE_PROGRESS_S and done < total:
                ctx.progress(i + spec.block * done / total, n_pred, f"step {i + 1}/{n_pred}: denoising {done}/{total}",
                             denoised=done, of=total)

        ctx.check()
        out = wm.rollout(lat, steps_t, sampler, seed=spec.seed, time_skip=spec.time_skip,
                         block=spec.block, feedback=spec.feedback, on_step=on_step, on_denoise=on_denoise)
        pred = np.stack(frames, 1)                                 # (N, P, H, W, 3)
        step_poses = paths.steps_to_poses(start, steps)
        # The model imagines the path as given (through walls, if it goes so); the truth is where the robot gets to.
        walked, bumped = paths.walk(frames_src.world_map, start, step_poses)
        truth_poses = walked[spec.time_skip - 1::spec.time_skip]
        walls = np.flatnonzero(bumped.reshape(n_pred, spec.time_skip).any(1)).tolist()   # predictions that bumped
        rel = out.poses[0].double().cpu().numpy()                  # (P, 3) relative to the start
        poses = A.compose(np.broadcast_to(start, rel.shape), rel)
        prev = np.concatenate([start[None], poses[:-1]], 0)
        pred_steps = A.relative_pose(prev, poses)
        card = self.card if wm is self.wm else (self.extra.get(spec.model) or (None, {}))[1]
        warnings = [] if card.get("trained", True) else [card.get("warning")]
        if spec.block * spec.time_skip > wm.max_time_shift:
            warnings.append(f"Time shifts beyond training: this rollout predicts up to {spec.block * spec.time_skip} "
                            f"frames ahead of a window (block {spec.block} x time skip {spec.time_skip}); the model "
                            f"was trained on at most {wm.max_time_shift}, so expect those frames to degrade.")
        truth, truth_info = frames_src.truth(truth_poses, size, spec.time_skip)
        if frames_src.world_map is not None:
            truth_info = {**truth_info, "poses": np.round(truth_poses, 5).tolist(), "walls": walls}
        warnings.append(paths.wall_warning(len(walls), n_pred))
        warnings.append(paths.support_warning(truth_info.get("off_support", []), n_pred,
                                              truth_info.get("support_radius_m", 0.0)))
        if frames_src.warning:
            warnings.insert(0, frames_src.warning)  # the first thing to know about an uploaded image
        result = RolloutResult(id="r-" + secrets.token_hex(6), spec=spec, pred=pred, truth=truth, context=context,
                               poses=poses, step_poses=step_poses, pred_steps=pred_steps,
                               timestep_spacing=sampler.timestep_spacing,
                               warning=" ".join(w for w in warnings if w) or None,
                               truth_info=truth_info)
        if truth is not None:
            result.psnr, result.ssim = image_metrics(pred[0], truth)
        if n > 1:
            result.spread = [round(float(v), 3) for v in pred.astype(np.float32).std(0).mean((1, 2, 3))]
            result.meter = meter.read(pred, out.latents, meter.calibration_for(wm.name),
                                      sampler=f"{spec.sampler}{spec.sampler_steps}")
        for i in range(n_pred):                                   # encode everything the page will ask for
            result.image_png("pred", i)
            if truth is not None:
                result.image_png("truth", i)
        total = (time.perf_counter() - t_start) * 1000
        result.timing = {"compute_ms": round(total, 2), "per_prediction_ms": step_ms,
                         "spacing": wm.spacing, "forward_ms_batch1": round(self.forward_ms, 3)}
        self.results.put(result.id, result)
        return result

    # ------------------------------------------------------------------ live drive
    def drive_reset(self, source: Source, start) -> DriveState:
        frames = self.frames_of(source)
        context = self.context_images(frames, start)
        latents = self.wm.encode(T.images_to_tensor(context))[None]
        return DriveState(latents=latents, pose=np.asarray(start, np.float64), frames=frames, context=context)

    def drive_step(self, state: DriveState, delta: np.ndarray, k: int, settings: SamplerSettings,
                   seed: int) -> DriveFrame:
        """One step of ``delta`` (dx, dy, dyaw) over ``k`` frames, at the world's speed and stopped or slid by walls.
        The model is given the motion the robot really made, so that its frame stands where the drive's pose does."""
        t0 = time.perf_counter()
        wm = self.wm
        step, max_move, capped = paths.at_world_speed(delta, k, self.spacing)
        reached, bumped = paths.walk(state.frames.world_map, state.pose, A.compose(state.pose, step)[None])
        moved = A.relative_pose(state.pose, reached[0])
        sampler = wm.sampler(settings.sampler, settings.steps, timestep_spacing=settings.timestep_spacing)
        z = wm.predict(state.latents, torch.as_tensor(moved, dtype=torch.float32)[None], k, sampler,
                       seed=seed + state.t)
        frame = T.tensor_to_images(wm.decode(z))[0]
        state.latents = torch.cat([state.latents[:, 1:], z[:, None]], 1)
        state.pose = reached[0]
        state.t += 1
        state.collisions += int(bumped[0])
        truth = None
        metrics = {}
        frames, info = state.frames.truth(state.pose[None], self.image_size)
        if frames is not None:
            truth = frames[0]
            if info.get("kind") == "nearest_recorded":
                metrics["truth_frame"], metrics["truth_distance"] = info["indices"][0], info["distance"][0]
            ps, ss = image_metrics(frame[None], truth[None])
            metrics.update({"psnr": ps[0], "ssim": ss[0]})
        return DriveFrame(frame=frame, truth=truth, frame_png=png_bytes(frame), truth_png=png_bytes(truth) if truth is not None else None,
                          pose=state.pose.tolist(), t=state.t, metrics=metrics,
                          action=paths.model_actions(moved, self.spacing).tolist(), metric=moved.tolist(),
                          collided=bool(bumped[0]), collisions=state.collisions, seconds=k / FPS,
                          off_support=bool(info.get("off_support")),
                          max_move_m=max_move, capped=capped, compute_ms=round((time.perf_counter() - t0) * 1000, 2))
