"""``nwm eval``: the world model's quality on held-out data, against baselines and nulls (docs/design.md,
Evaluation rules).

Protocols, on any NWM-format split (the embedded world adds what real data lacks, the truth at any pose):
- one-shot prediction at horizons k (frames) from 4 ground-truth context frames, scored against the ground
  truth beside copy-last-frame, the mean frame of the training set, the prediction with another example's
  action (shuffled), the blur-oracle null (embedded world: the mean of 12 renders jittered around the truth)
  and the autoencoder's reconstruction (the ceiling); and the official sampler (DDPM 250) on the first
  ``official_n`` examples, beside the default fast path;
- pose retrieval (embedded world only; ``nwm.evaluation.oracle``): coarse (the truth among 9 fixed views,
  chance 1/9) and hard (a fine ring and random reachable poses nearby, random ties, chance per set);
- shuffled actions at one horizon: the prediction with the true action must be nearer the truth than the
  prediction (same noise) with another example's action;
- autoregressive rollouts following ground-truth actions, error per step, with latent feedback and with
  the official decode -> re-encode.
Every image set is scored by PSNR, SSIM and the sharpness ratio (gradient energy of the image over that of
the truth, median over examples: a hedging blur scores below 1), and LPIPS-Alex and DreamSim wherever their
files are present (``nwm.metrics.perceptual``); FID of the predictions against the truth per horizon and per
rollout step (and of the reconstructions, the ceiling) wherever the Inception weights are
(``nwm.metrics.fid``); the absent ones are listed under ``skipped_metrics`` with the reason. Every stated
difference is paired, with its standard error and 95 % interval (``nwm.metrics.stats``); ``provenance``
records the weights' sha256, the commit, the world and the command (``nwm.evaluation.provenance``).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from nwm.data import actions as A
from nwm.data.datasets import RolloutEvalDataset, TimeEvalDataset, TrajectorySplit, collate
from nwm.data.source import DataSource
from nwm.data.transforms import images_to_tensor
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS
from nwm.evaluation.oracle import COARSE_CANDIDATES, Oracle
from nwm.evaluation.provenance import provenance
from nwm.evaluation.report import rollout_grid_png
from nwm.evaluation.scores import ONE_SHOT_PAIRS, OFFICIAL_PAIR, ROLLOUT_PAIRS, ScoreBook, StepBook
from nwm.metrics.fid import FID, FIDWeightsMissing, load_fid_network
from nwm.metrics.image import PSNR_CAP_DB
from nwm.metrics.perceptual import PERCEPTUAL, available_distances
from nwm.world_model import FEEDBACK_MODES

OFFICIAL_SAMPLER = ("ddpm", 250)  # the official protocol's sampler, with the leading timestep spacing
OFFICIAL_SPACING = "leading"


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
    official_n: int = 0  # one-shot examples also scored with the official sampler (`nwm eval`: 50 by default)
    official_sampler: tuple = OFFICIAL_SAMPLER  # (kind, steps), leading spacing
    extra: dict = field(default_factory=dict)


def settings_sampler(wm, settings: EvalSettings):
    return wm.sampler(settings.sampler, settings.steps, timestep_spacing=settings.timestep_spacing)


def official_sampler(wm, settings: EvalSettings):
    kind, steps = settings.official_sampler
    return wm.sampler(kind, steps, timestep_spacing=OFFICIAL_SPACING)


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


def _other_index(n: int) -> np.ndarray:
    return np.roll(np.arange(n), 1)  # every example paired with another one, deterministically


def _score_retrieval(book: ScoreBook, oracle: Oracle, images: dict, batch, j: int, first: int, seed: int) -> list:
    """Coarse and hard retrieval of every image set of horizon index ``j`` (images[s] covers the batch's first
    len(images[s]) examples) as '<s>_hit' and '<s>_hard_hit'; returns the sizes of the hard sets."""
    k = int(batch["horizons"][0, j])
    last_pose, target_pose = batch["context_poses"][:, -1].numpy(), batch["target_poses"][:, j].numpy()
    other = _other_index(len(target_pose))
    other_reach = A.compose(last_pose, A.relative_pose(last_pose[other], target_pose[other]))
    sizes, hits = [], {s: ([], []) for s in images}
    for i, name in enumerate(batch["traj_name"]):
        example = first + i  # the seeds follow the example, not the batch it falls in
        coarse = oracle.views(name, oracle.coarse_candidates(target_pose[i], last_pose[i], other_reach[i]))
        hard_poses = oracle.hard_candidates(name, target_pose[i], np.random.default_rng([seed, example, k]))
        hard = oracle.views(name, hard_poses)
        sizes.append(len(hard))
        for source, imgs in images.items():
            if i < len(imgs):
                hits[source][0].append(oracle.hits(imgs[i:i + 1], coarse))
                hits[source][1].append(oracle.hits(imgs[i:i + 1], hard, np.random.default_rng([seed, example, k, 2])))
    for source, (coarse_hits, hard_hits) in hits.items():
        book.add(source, "hit", coarse_hits)
        book.add(source, "hard_hit", hard_hits)
    return sizes


def _one_shot_images(wm, context, batch, j: int, mean_img, settings: EvalSettings, first: int,
                     oracle: Oracle | None) -> dict:
    """Every image set of horizon index ``j`` for one batch (context: its latents): the model, its
    shuffled-action twin (same noise), the baselines, the blur null (with an oracle), and the official sampler
    on the batch's examples among the first ``official_n``."""
    k = int(batch["horizons"][0, j])
    target = batch["targets"][:, j]
    last_pose, target_pose = batch["context_poses"][:, -1].numpy(), batch["target_poses"][:, j].numpy()
    deltas = torch.from_numpy(A.relative_pose(last_pose, target_pose)).float()
    predict = lambda d, sampler, m: wm.decode(wm.predict(context[:m], d[:m], k, sampler,
                                                         seed=settings.seed + first)).cpu()
    n = len(target)
    images = {"model": predict(deltas, settings_sampler(wm, settings), n),
              "shuffled": predict(deltas[_other_index(n)], settings_sampler(wm, settings), n),
              "copy": batch["context"][:, -1], "mean": mean_img.expand_as(target),
              "ae": wm.decode(wm.encode(target)).cpu()}
    if oracle is not None:
        rng = lambda i: np.random.default_rng([settings.seed, first + i, k, 1])
        images["blur"] = torch.stack([oracle.blur_null(name, target_pose[i], rng(i))
                                      for i, name in enumerate(batch["traj_name"])])
    official = min(n, max(0, settings.official_n - first))
    if official:
        images["official"] = predict(deltas, official_sampler(wm, settings), official)
    return images


def evaluate_one_shot(wm, split: TrajectorySplit, mean_img: torch.Tensor, settings: EvalSettings,
                      oracle: Oracle | None = None, progress: bool = True, distances=None,
                      fid_network=None) -> dict:
    ds = TimeEvalDataset(split, horizons=settings.horizons, n=settings.n_one_shot, seed=settings.seed)
    books = {k: ScoreBook() for k in settings.horizons}
    hard_sizes = {k: [] for k in settings.horizons}
    fids = {k: FID(fid_network, ("model", "ae")) for k in settings.horizons} if fid_network else {}
    shuffled = {"true_err": [], "shuffled_err": []}
    examples = []
    from tqdm.auto import tqdm
    bar = tqdm(total=len(ds), desc="one-shot", disable=not progress)
    for sl in _batches(len(ds), settings.batch_size):
        batch = collate(ds, range(sl.start, sl.stop))
        context = wm.encode(batch["context"])  # (n, ctx, C, h, w)
        for j, k in enumerate(settings.horizons):
            target = batch["targets"][:, j]
            images = _one_shot_images(wm, context, batch, j, mean_img, settings, sl.start, oracle)
            for source, img in images.items():
                books[k].add_images(source, img, target[:len(img)], distances)
            if fids:
                fids[k].add(target, model=images["model"], ae=images["ae"])
            if oracle is not None:
                hard_sizes[k] += _score_retrieval(books[k], oracle, images, batch, j, sl.start, settings.seed)
            if k == settings.shuffle_horizon:
                pred, pred_other = images["model"], images["shuffled"]
                shuffled["true_err"] += ((pred - target) ** 2).mean((1, 2, 3)).tolist()
                shuffled["shuffled_err"] += ((pred_other - target) ** 2).mean((1, 2, 3)).tolist()
                if len(examples) < 8:
                    examples.append((batch["context"][:4, -1], target[:4], pred[:4], pred_other[:4]))
        bar.update(len(batch["context"]))
    bar.close()
    result = {f"k{k}": _horizon_summary(books[k], hard_sizes[k], fids.get(k)) for k in settings.horizons}
    true_err, shuf_err = np.asarray(shuffled["true_err"]), np.asarray(shuffled["shuffled_err"])
    if len(true_err):
        result["shuffled_actions"] = {
            "k": settings.shuffle_horizon, "n": int(len(true_err)),
            # Ties (a model that ignores the action predicts the same frame) count half: chance is 50 %.
            "true_nearer_fraction": float(np.mean((true_err < shuf_err) + 0.5 * (true_err == shuf_err))),
            "error_ratio": float(shuf_err.mean() / max(true_err.mean(), 1e-12)),
        }
    result["examples"] = {"requested": settings.n_one_shot, "scored": len(ds)}
    if len(ds) < settings.n_one_shot:   # the split has fewer windows than asked for: say how many, and why
        result["examples"]["why"] = (
            f"the test split ({len(split.names)} trajectories) holds {len(ds)} windows of {ds.context_size} context "
            f"and {int(max(settings.horizons))} future frames, one every 8 frames; all of them were scored")
    result["_examples"] = examples
    result["_books"] = books  # per-example scores, for differences against another model on the same examples
    return result


def _horizon_summary(book: ScoreBook, hard_sizes: list, fid: FID | None) -> dict:
    summary = book.summary()
    summary["n"] = len(book.get("model", "psnr"))
    summary["official_n"] = len(book.get("official", "psnr"))
    if hard_sizes:  # chance of each set is 1 / its size; the protocol's chance is their mean
        summary["coarse_chance"] = 1 / COARSE_CANDIDATES
        summary["hard_chance"] = float(np.mean(1 / np.asarray(hard_sizes)))
        summary["hard_candidates"] = float(np.mean(hard_sizes))
    if fid is not None:
        for name in fid.fakes:
            summary[f"{name}_fid"] = fid.value(name)
    summary["differences"] = book.differences((*ONE_SHOT_PAIRS, OFFICIAL_PAIR))
    return summary


def _rollout_blur(oracle: Oracle, batch, first: int, seed: int) -> torch.Tensor:
    """(n, T, 3, H, W): the blur null at every step of every rollout of a batch."""
    poses = batch["target_poses"].numpy()
    return torch.stack([torch.stack([oracle.blur_null(name, poses[i, t], np.random.default_rng([seed, first + i, t, 3]))
                                     for t in range(poses.shape[1])])
                        for i, name in enumerate(batch["traj_name"])])


def evaluate_rollouts(wm, split: TrajectorySplit, mean_img: torch.Tensor, settings: EvalSettings,
                      feedback: str, block: int = 1, progress: bool = True, distances=None,
                      fid_network=None, oracle: Oracle | None = None) -> dict:
    ds = RolloutEvalDataset(split, fps=settings.rollout_fps, steps=settings.rollout_steps,
                            n=settings.n_rollouts, seed=settings.seed)
    sampler = settings_sampler(wm, settings)
    book = StepBook()
    step_fids = [FID(fid_network) for _ in range(settings.rollout_steps)] if fid_network else []
    examples, context_noise = None, None
    from tqdm.auto import tqdm
    bar = tqdm(total=len(ds), desc=f"rollouts ({feedback}, block {block})", disable=not progress)
    for sl in _batches(len(ds), settings.batch_size):
        batch = collate(ds, range(sl.start, sl.stop))
        # Per-frame steps of the true path; the rollout composes them per stride (time skip, Eq. 2).
        out = wm.rollout(wm.encode(batch["context"]), batch["frame_steps"], sampler, seed=settings.seed + sl.start,
                         time_skip=ds.stride, block=block, feedback=feedback, context_noise=settings.context_noise)
        context_noise = out.context_noise  # the std the rollout resolved (settings', else the model's)
        frames = out.frames(wm).cpu()  # (n, T, 3, H, W)
        targets = batch["targets"]
        images = {"model": frames, "copy": batch["context"][:, -1:].expand_as(targets),
                  "mean": mean_img.expand_as(targets)}
        if oracle is not None:
            images["blur"] = _rollout_blur(oracle, batch, sl.start, settings.seed)
        for source, img in images.items():
            book.add_images(source, img, targets, distances)
        for i, fid in enumerate(step_fids):
            fid.add(targets[:, i], model=frames[:, i])
        if examples is None:
            examples = (batch["context"][:4, -1], targets[:4], frames[:4])
        bar.update(len(targets))
    bar.close()
    per_step = book.per_step()
    if step_fids:
        per_step["model_fid"] = [fid.value() for fid in step_fids]
    return {"feedback": feedback, "block": block, "steps": settings.rollout_steps, "fps": settings.rollout_fps,
            "context_noise": context_noise, "n": len(ds), "per_step": per_step,
            "differences": book.differences(ROLLOUT_PAIRS), "_examples": examples,
            "_book": book}  # per-example scores, for differences against another setting on the same rollouts


def _public(d):
    if isinstance(d, dict):
        return {k: _public(v) for k, v in d.items() if not k.startswith("_")}
    if isinstance(d, list):
        return [_public(v) for v in d]
    return d


def _header(wm, settings: EvalSettings, dataset_dir, train_dataset_dir) -> dict:
    official = f"{settings.official_sampler[0]}{settings.official_sampler[1]}" if settings.official_n else None
    return {"model": wm.name, "sampler": f"{settings.sampler}{settings.steps}",
            "timestep_spacing": settings_sampler(wm, settings).timestep_spacing,
            "official_sampler": official, "dataset": str(dataset_dir), "mean_frame_dataset": str(train_dataset_dir),
            "precision": wm.precision, "compiled": wm.compiled, "psnr_cap_db": PSNR_CAP_DB,
            "settings": {k: v for k, v in settings.__dict__.items() if k != "extra"}}


def evaluate(wm, data: DataSource, *, train_data: DataSource | None = None, image_size=64,
             settings: EvalSettings | None = None, out_dir=None, progress: bool = True,
             weights: dict | None = None) -> dict:
    """Run every protocol on ``data``'s test split; print nothing; write ``eval.json`` and ``rollouts.png``
    (``rollouts_block<b>.png`` for the other block sizes) into ``out_dir``. The mean-frame baseline is the mean
    of ``train_data``'s training split, default ``data``'s: a test-only world (e.g. validation maps for
    choosing settings without looking at the test maps) keeps the training set's mean frame. ``weights``
    ({role: file}) are the files scored, digested into ``provenance``."""
    settings = settings or EvalSettings()
    train_data = train_data or data
    opened = lambda source, split: source.open_split(split, image_size=image_size, preload=True, progress=progress)
    test = opened(data, "test")
    mean_img = mean_frame(opened(train_data, "train"))
    dataset_dir, train_dataset_dir = data.root, train_data.root
    oracle = Oracle(dataset_dir, image_size) if Oracle.available(dataset_dir) else None
    start = time.time()
    results = _header(wm, settings, dataset_dir, train_dataset_dir)
    distances, results["skipped_metrics"] = available_distances(settings.perceptual)
    fid_network = None
    if settings.fid:
        try:
            fid_network = load_fid_network().to(wm.device)
        except FIDWeightsMissing as e:
            results["skipped_metrics"]["fid"] = str(e)
    results["one_shot"] = evaluate_one_shot(wm, test, mean_img, settings, oracle, progress, distances, fid_network)
    results["rollouts"] = [evaluate_rollouts(wm, test, mean_img, settings, fb, block, progress, distances,
                                             fid_network, oracle)
                           for block in settings.rollout_blocks for fb in settings.feedback_modes
                           if settings.n_rollouts > 0]  # 0: the one-shot protocol only
    results["seconds"] = time.time() - start
    # Last, so that readers that list a results file's numbers (a model card) meet the scores first.
    results["provenance"] = provenance(weights or {}, dataset_dir, train_dataset_dir)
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
