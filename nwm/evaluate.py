"""``nwm eval``: the world model's quality on held-out data, against baselines (DESIGN §4).

Protocols, on any NWM-format split (the embedded world adds what real data lacks, the truth at any pose):
- one-shot prediction at horizons k (frames) from 4 ground-truth context frames: PSNR / SSIM vs the
  ground truth, beside copy-last-frame, the mean frame of the training set, and the autoencoder's
  reconstruction (the ceiling);
- pose retrieval (embedded world only): the prediction must be nearest (SSIM) to the truth's view among
  9 rendered views (the target pose; +-0.5 m forward; +-0.5 m sideways; +-20 deg yaw; the context pose;
  the pose another example's action reaches). Chance is 1/9;
- shuffled actions at one horizon: the prediction with the true action must be nearer the truth than the
  prediction (same noise) with another example's action;
- autoregressive rollouts following ground-truth actions, error per step, with latent feedback and with
  the official decode -> re-encode.
Every image score is PSNR and SSIM, and LPIPS-Alex and DreamSim wherever their files are present
(``nwm.metrics.perceptual``); FID of the predictions against the truth per horizon and per rollout step
(and of the reconstructions, the ceiling) wherever the Inception weights are (``nwm.metrics.fid``). The
absent ones are listed under ``skipped_metrics`` with the reason.
"""
from __future__ import annotations

import json
import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from nwm.data import actions as A
from nwm.data.datasets import RolloutEvalDataset, TimeEvalDataset, TrajectorySplit, collate
from nwm.data.transforms import images_to_tensor, tensor_to_images
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS
from nwm.metrics.image import PSNR_CAP_DB, capped_psnr, ssim
from nwm.metrics.fid import FID, FIDWeightsMissing, load_fid_network
from nwm.metrics.perceptual import PERCEPTUAL, available_distances
from nwm.world_model import FEEDBACK_MODES

RETRIEVAL_OFFSETS = (  # metric offsets (dx, dy, dyaw) applied in the target's frame
    (0.5, 0.0, 0.0), (-0.5, 0.0, 0.0), (0.0, 0.5, 0.0), (0.0, -0.5, 0.0),
    (0.0, 0.0, math.radians(20)), (0.0, 0.0, -math.radians(20)),
)


@dataclass
class EvalSettings:
    horizons: tuple = (1, 2, 4, 8)
    shuffle_horizon: int = 4
    n_one_shot: int = 500
    n_rollouts: int = 150
    rollout_steps: int = 16
    rollout_fps: int = 4
    sampler: str = DEFAULT_SAMPLER_KIND
    steps: int = DEFAULT_SAMPLER_STEPS
    timestep_spacing: str | None = None  # None: the model's default (WorldModel.default_timestep_spacing)
    batch_size: int = 64
    seed: int = 0
    feedback_modes: tuple = FEEDBACK_MODES
    rollout_blocks: tuple = (1,)  # predictions per feedback hop (WorldModel.rollout's block)
    context_noise: float | None = None  # std added to fed-back frames (None: the model's rollout_context_noise)
    perceptual: tuple = PERCEPTUAL  # distances reported when their files are here (the others: skipped_metrics)
    fid: bool = True  # FID of the predictions vs the truth per horizon / rollout step, when its weights are here
    extra: dict = field(default_factory=dict)


def settings_sampler(wm, settings: EvalSettings):
    return wm.sampler(settings.sampler, settings.steps, timestep_spacing=settings.timestep_spacing)


def _batches(n: int, size: int):
    for start in range(0, n, size):
        yield slice(start, min(n, start + size))


def mean_frame(split: TrajectorySplit, max_frames: int = 4000, seed: int = 0) -> torch.Tensor:
    """The mean image (3, H, W) in [-1, 1] of a split's frames (a strong blur baseline)."""
    rng = np.random.default_rng(seed)
    frames = []
    for name in split.names:
        t = split.length(name)
        frames.append(split.frames.frames(name, rng.choice(t, min(t, 8), replace=False)))
    frames = np.concatenate(frames)[:max_frames]
    return images_to_tensor(frames).mean(0)


def _scores(pred, target, distances=None) -> dict:
    """PSNR and SSIM per image, and each perceptual distance given (``nwm.metrics.perceptual``)."""
    scores = {"psnr": capped_psnr(pred, target), "ssim": ssim(pred, target)}
    for name, distance in (distances or {}).items():
        scores[name] = distance(pred, target).float()
    return scores


class Retrieval:
    """Pose retrieval against the oracle's renders (embedded world)."""

    def __init__(self, dataset_dir, image_size: int):
        from nwm.worlds.dataset import map_for_trajectory, oracle_render_settings
        self.dataset_dir, self.image_size, self._maps = Path(dataset_dir), image_size, {}
        self._map_for = map_for_trajectory
        self.render_settings = oracle_render_settings(self.dataset_dir)

    @staticmethod
    def available(dataset_dir) -> bool:
        return (Path(dataset_dir) / "trajectories.json").is_file()

    def world_map(self, traj_name):
        name = traj_name
        if name not in self._maps:
            self._maps[name] = self._map_for(self.dataset_dir, traj_name)
        return self._maps[name]

    def candidate_poses(self, target_pose, context_pose, other_target_pose) -> np.ndarray:
        """(9, 3) world poses; index 0 is the truth."""
        offsets = np.asarray(RETRIEVAL_OFFSETS)
        shifted = A.compose(np.repeat(target_pose[None], len(offsets), 0), offsets)
        return np.concatenate([target_pose[None], shifted, context_pose[None], other_target_pose[None]])

    def views(self, traj_name, poses) -> torch.Tensor:
        from nwm.worlds.render import render
        frames = render(self.world_map(traj_name), poses, size=self.image_size, **self.render_settings)
        return images_to_tensor(frames)

    def hits(self, preds: torch.Tensor, traj_names, candidate_poses: np.ndarray) -> np.ndarray:
        """(N,) bool: prediction i is nearest (SSIM) to the truth among its 9 views."""
        out = []
        for i, name in enumerate(traj_names):
            views = self.views(name, candidate_poses[i])
            sims = ssim(preds[i:i + 1].expand_as(views), views)
            out.append(int(torch.argmax(sims)) == 0)
        return np.asarray(out)


def _other_index(n: int) -> np.ndarray:
    return np.roll(np.arange(n), 1)  # every example paired with another one, deterministically


def evaluate_one_shot(wm, split: TrajectorySplit, mean_img: torch.Tensor, settings: EvalSettings,
                      retrieval: Retrieval | None = None, progress: bool = True, distances=None,
                      fid_network=None) -> dict:
    ds = TimeEvalDataset(split, horizons=settings.horizons, n=settings.n_one_shot, seed=settings.seed)
    sampler = settings_sampler(wm, settings)
    per = {k: defaultdict(list) for k in settings.horizons}
    fids = {k: FID(fid_network, ("model", "ae")) for k in settings.horizons} if fid_network else {}
    shuffled = {"true_err": [], "shuffled_err": []}
    examples = []
    from tqdm.auto import tqdm
    bar = tqdm(total=len(ds), desc="one-shot", disable=not progress)
    for sl in _batches(len(ds), settings.batch_size):
        batch = collate(ds, range(sl.start, sl.stop))
        n = batch["context"].shape[0]
        context = wm.encode(batch["context"])  # (n, ctx, C, h, w)
        last_pose = batch["context_poses"][:, -1].numpy()
        for j, k in enumerate(settings.horizons):
            target = batch["targets"][:, j]
            target_pose = batch["target_poses"][:, j].numpy()
            deltas = torch.from_numpy(A.relative_pose(last_pose, target_pose)).float()
            pred = wm.decode(wm.predict(context, deltas, k, sampler, seed=settings.seed + sl.start))
            copy = batch["context"][:, -1]
            recon = wm.decode(wm.encode(target))
            for name, img in (("model", pred), ("copy", copy), ("mean", mean_img.expand_as(target)), ("ae", recon)):
                for metric, values in _scores(img, target, distances).items():
                    per[k][f"{name}_{metric}"] += values.tolist()
            if fids:
                fids[k].add(target, model=pred, ae=recon)
            if retrieval is not None:
                other = _other_index(n)
                other_reach = A.compose(last_pose, A.relative_pose(last_pose[other], target_pose[other]))
                cands = np.stack([retrieval.candidate_poses(target_pose[i], last_pose[i], other_reach[i])
                                  for i in range(n)])
                for name, img in (("model", pred), ("copy", copy), ("ae", recon)):
                    per[k][f"{name}_hit"] += retrieval.hits(img, batch["traj_name"], cands).tolist()
            if k == settings.shuffle_horizon:
                other = _other_index(n)
                pred_other = wm.decode(wm.predict(context, deltas[other], k, sampler, seed=settings.seed + sl.start))
                shuffled["true_err"] += ((pred - target) ** 2).mean((1, 2, 3)).tolist()
                shuffled["shuffled_err"] += ((pred_other - target) ** 2).mean((1, 2, 3)).tolist()
                if len(examples) < 8:
                    examples.append((batch["context"][:4, -1], target[:4], pred[:4], pred_other[:4]))
        bar.update(n)
    bar.close()
    result = {}
    for k, values in per.items():
        result[f"k{k}"] = {m: float(np.mean(v)) for m, v in values.items() if v}
        result[f"k{k}"]["n"] = len(values["model_psnr"])
        if fids:
            for name in fids[k].fakes:
                result[f"k{k}"][f"{name}_fid"] = fids[k].value(name)
    true_err, shuf_err = np.asarray(shuffled["true_err"]), np.asarray(shuffled["shuffled_err"])
    if len(true_err):
        result["shuffled_actions"] = {
            "k": settings.shuffle_horizon, "n": int(len(true_err)),
            # Ties (a model that ignores the action predicts the same frame) count half: chance is 50 %.
            "true_nearer_fraction": float(np.mean((true_err < shuf_err) + 0.5 * (true_err == shuf_err))),
            "error_ratio": float(shuf_err.mean() / max(true_err.mean(), 1e-12)),
        }
    result["_examples"] = examples
    return result


def evaluate_rollouts(wm, split: TrajectorySplit, mean_img: torch.Tensor, settings: EvalSettings,
                      feedback: str, block: int = 1, progress: bool = True, distances=None,
                      fid_network=None) -> dict:
    ds = RolloutEvalDataset(split, fps=settings.rollout_fps, steps=settings.rollout_steps,
                            n=settings.n_rollouts, seed=settings.seed)
    sampler = settings_sampler(wm, settings)
    rows = defaultdict(list)
    step_fids = [FID(fid_network) for _ in range(settings.rollout_steps)] if fid_network else []
    examples, context_noise = None, None
    from tqdm.auto import tqdm
    bar = tqdm(total=len(ds), desc=f"rollouts ({feedback}, block {block})", disable=not progress)
    for sl in _batches(len(ds), settings.batch_size):
        batch = collate(ds, range(sl.start, sl.stop))
        n = batch["context"].shape[0]
        # Per-frame steps of the true path; the rollout composes them per stride (time skip, Eq. 2).
        out = wm.rollout(wm.encode(batch["context"]), batch["frame_steps"], sampler, seed=settings.seed + sl.start,
                         time_skip=ds.stride, block=block, feedback=feedback, context_noise=settings.context_noise)
        context_noise = out.context_noise  # the std the rollout resolved (settings', else the model's)
        frames = out.frames(wm)  # (n, T, 3, H, W)
        targets = batch["targets"]
        flat = lambda x: x.flatten(0, 1)
        t = targets.shape[1]
        copy = batch["context"][:, -1:].expand_as(targets)
        for name, img in (("model", frames), ("copy", copy), ("mean", mean_img.expand_as(targets))):
            for metric, values in _scores(flat(img), flat(targets), distances).items():
                rows[f"{name}_{metric}"].append(values.view(n, t))
        for i, fid in enumerate(step_fids):
            fid.add(targets[:, i], model=frames[:, i])
        if examples is None:
            examples = (batch["context"][:4, -1], targets[:4], frames[:4])
        bar.update(n)
    bar.close()
    per_step = {m: torch.cat(v).mean(0).tolist() for m, v in rows.items()}
    if step_fids:
        per_step["model_fid"] = [fid.value() for fid in step_fids]
    return {"feedback": feedback, "block": block, "steps": settings.rollout_steps, "fps": settings.rollout_fps,
            "context_noise": context_noise, "n": len(ds), "per_step": per_step, "_examples": examples}


def rollout_grid_png(path, rollout_result, one_shot_result=None) -> Path:
    """Rows of ground truth and prediction for several held-out rollouts (what the README shows)."""
    import cv2
    last, targets, frames = rollout_result["_examples"]
    rows = []
    for i in range(targets.shape[0]):
        gt = np.concatenate([tensor_to_images(last[i:i + 1])[0]] + list(tensor_to_images(targets[i])), 1)
        pr = np.concatenate([tensor_to_images(last[i:i + 1])[0]] + list(tensor_to_images(frames[i])), 1)
        rows += [gt, pr, np.full((4, gt.shape[1], 3), 255, np.uint8)]
    grid = np.concatenate(rows, 0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(cv2.resize(grid, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST),
                                        cv2.COLOR_RGB2BGR))
    return path


def format_table(results: dict) -> str:
    lines = ["one-shot            PSNR model/copy/mean/AE        SSIM model/copy/mean/AE        retrieval model/copy/AE"]
    for key, r in results["one_shot"].items():
        if not key.startswith("k"):
            continue
        hit = lambda m: f"{100 * r[m]:5.1f}%" if m in r else "  n/a"
        lines.append(f"  {key:<5} (n={r['n']:3d})  {r['model_psnr']:5.2f} {r['copy_psnr']:5.2f} {r['mean_psnr']:5.2f} "
                     f"{r['ae_psnr']:5.2f}     {r['model_ssim']:.3f} {r['copy_ssim']:.3f} {r['mean_ssim']:.3f} "
                     f"{r['ae_ssim']:.3f}     {hit('model_hit')} {hit('copy_hit')} {hit('ae_hit')}")
    horizons = {key: r for key, r in results["one_shot"].items() if key.startswith("k")}
    for key, r in horizons.items():
        for metric in PERCEPTUAL:
            if f"model_{metric}" in r:
                lines.append(f"  {key:<5} {metric} (lower is better) model/copy/mean/AE  " + " ".join(
                    f"{r[f'{name}_{metric}']:.3f}" for name in ("model", "copy", "mean", "ae")))
        if r.get("model_fid") is not None:
            lines.append(f"  {key:<5} FID (lower is better) model {r['model_fid']:.2f}  AE {r['ae_fid']:.2f}")
    for metric, why in results.get("skipped_metrics", {}).items():
        lines.append(f"  {metric} skipped: {why}")
    sh = results["one_shot"].get("shuffled_actions")
    if sh:
        lines.append(f"  shuffled actions at k={sh['k']}: true nearer {100 * sh['true_nearer_fraction']:.1f}%, "
                     f"error ratio {sh['error_ratio']:.2f}x")
    for ro in results.get("rollouts", []):
        ps = ro["per_step"]
        hops = f", fed back every {ro['block']} steps" if ro.get("block", 1) > 1 else ""
        hops += f", fed-back frames noised by std {ro['context_noise']:g}" if ro.get("context_noise") else ""
        lines.append(f"rollout {ro['steps']} steps at {ro['fps']} fps, {ro['feedback']} feedback{hops} (n={ro['n']}): "
                     f"PSNR per step model / copy / mean")
        for i in range(ro["steps"]):
            perceptual = "".join(f"   {m} {ps[f'model_{m}'][i]:.3f} / {ps[f'copy_{m}'][i]:.3f} / "
                                 f"{ps[f'mean_{m}'][i]:.3f}" for m in PERCEPTUAL if f"model_{m}" in ps)
            lines.append(f"  step {i + 1:2d}: {ps['model_psnr'][i]:5.2f} / {ps['copy_psnr'][i]:5.2f} / "
                         f"{ps['mean_psnr'][i]:5.2f}   SSIM {ps['model_ssim'][i]:.3f} / {ps['copy_ssim'][i]:.3f} / "
                         f"{ps['mean_ssim'][i]:.3f}{perceptual}")
    return "\n".join(lines)


def _public(d):
    if isinstance(d, dict):
        return {k: _public(v) for k, v in d.items() if not k.startswith("_")}
    if isinstance(d, list):
        return [_public(v) for v in d]
    return d


def evaluate(wm, *, dataset_dir, test_split, train_split, data_config=None, image_size=64,
             settings: EvalSettings | None = None, out_dir=None, progress: bool = True,
             train_dataset_dir=None, train_data_config=None) -> dict:
    """Run every protocol; print nothing; write ``eval.json`` and ``rollouts.png`` (``rollouts_block<b>.png``
    for the other block sizes) into ``out_dir``. ``train_split`` (the mean-frame baseline's images) lies in
    ``train_dataset_dir`` (read with ``train_data_config``), default ``dataset_dir``: a test-only world (e.g.
    validation maps for choosing settings without looking at the test maps) keeps the training set's mean
    frame."""
    settings = settings or EvalSettings()
    open_split = lambda root, d, config: TrajectorySplit.open(root, d, data_config=config, image_size=image_size,
                                                              preload=True, progress=progress)
    train_dataset_dir = train_dataset_dir or dataset_dir
    test = open_split(dataset_dir, test_split, data_config)
    train = open_split(train_dataset_dir, train_split, train_data_config or data_config)
    mean_img = mean_frame(train)
    retrieval = Retrieval(dataset_dir, image_size) if Retrieval.available(dataset_dir) else None
    start = time.time()
    results = {"model": wm.name, "sampler": f"{settings.sampler}{settings.steps}",
               "timestep_spacing": settings_sampler(wm, settings).timestep_spacing,
               "dataset": str(dataset_dir),
               "mean_frame_dataset": str(train_dataset_dir),
               "precision": wm.precision, "compiled": wm.compiled,
               "psnr_cap_db": PSNR_CAP_DB,
               "settings": {k: v for k, v in settings.__dict__.items() if k != "extra"}}
    distances, results["skipped_metrics"] = available_distances(settings.perceptual)
    fid_network = None
    if settings.fid:
        try:
            fid_network = load_fid_network().to(wm.device)
        except FIDWeightsMissing as e:
            results["skipped_metrics"]["fid"] = str(e)
    results["one_shot"] = evaluate_one_shot(wm, test, mean_img, settings, retrieval, progress, distances, fid_network)
    results["rollouts"] = [evaluate_rollouts(wm, test, mean_img, settings, fb, block, progress, distances, fid_network)
                           for block in settings.rollout_blocks for fb in settings.feedback_modes]
    results["seconds"] = time.time() - start
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        from nwm.fileio import atomic_write_bytes
        atomic_write_bytes(out_dir / "eval.json", json.dumps(_public(results), indent=1).encode())
        for ro in results["rollouts"]:  # the first feedback mode of each block size
            if ro["feedback"] == settings.feedback_modes[0]:
                first = ro["block"] == settings.rollout_blocks[0]
                rollout_grid_png(out_dir / ("rollouts.png" if first else f"rollouts_block{ro['block']}.png"), ro)
    return results
