"""The training recipe's departures, measured against the official choices at the same budget, JSON out.

    python bench/bench_recipe.py [--arms shipped eps-target official-shifts] [--steps 1200] [--n 300]

Each arm trains the embedded world model from scratch with ``configs/embedded_world_model.yaml`` and one
override set (below), for the same number of steps with the same seed, data and schedule length, under
``runs/recipe-<arm>/`` (resumable: a rerun continues or reuses a finished arm). Every arm is then scored on the
validation world (``--eval-data``, never the test maps) by the one-shot protocol of ``nwm eval`` (same examples,
same sampler, same seed): PSNR / SSIM against
the copy-last and mean-frame baselines, pose retrieval, and the shuffled-action test. Deltas are paired
differences against the ``shipped`` arm of the same run, on the same examples, with their standard errors. The loops' test-split losses are not compared across prediction targets (v and
eps losses have different scales); the one-shot metrics are.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.costs import VALIDATION_WORLD, MachineLoad, scored_split_and_mean_frame, write_result  # noqa: E402

from nwm.evaluate import EvalSettings, evaluate_one_shot  # noqa: E402
from nwm.evaluation.oracle import Oracle  # noqa: E402
from nwm.metrics.stats import paired_difference  # noqa: E402
from nwm.train.common import load_config, read_jsonl, with_overrides  # noqa: E402
from nwm.train.config import parse_config  # noqa: E402
from nwm.train.world_model import WorldModelConfig, train  # noqa: E402
from nwm.world_model import WorldModel  # noqa: E402

ARMS = {  # arm -> config overrides; "shipped" is the recipe configs/embedded_world_model.yaml ships
    "shipped": {},
    "eps-target": {"diffusion.predict_v": False},  # the official prediction target
    "official-shifts": {"data.min_offset": -64, "data.max_offset": 64},  # the official time-shift range
    "official-lr": {"train.lr": 8e-5, "train.lr_schedule": "constant", "train.warmup": 0},
    "official-ema": {"train.ema_decay": 0.9999, "train.ema_warmup": False},
}
METRICS = ("psnr", "ssim", "hit", "hard_hit")  # each arm's model scores, paired against the shipped arm's


def arm_config(base: dict, arm: str, steps: int, results_dir: str) -> dict:
    """The base config with the arm's overrides, shortened to ``steps`` (warm-up scaled down with it)."""
    shared_latents = Path(base.get("results_dir", "runs")) / base["run_name"]  # same autoencoder: one cache
    return with_overrides(base, {"train.warmup": min(base["train"].get("warmup", 0), steps // 4), **ARMS[arm],
                                 "results_dir": results_dir, "run_name": f"recipe-{arm}",
                                 "latents_dir": str(shared_latents), "train.total_steps": steps,
                                 "train.sample_every": steps, "train.keep_every": 10 * steps})


def arm_training(run_dir: Path, log_every: int) -> dict:
    log = read_jsonl(run_dir / "log.jsonl") if (run_dir / "log.jsonl").is_file() else []
    scored = [r for r in log if "test_loss" in r]
    last = scored[-1] if scored else {}
    return {"steps": log[-1]["step"] if log else 0,
            "train_seconds": round(sum(r["sec_per_step"] * log_every for r in log), 1),
            "test_loss": last.get("test_loss"), "test_loss_shuffled": last.get("test_loss_shuffled")}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/embedded_world_model.yaml")
    parser.add_argument("--arms", nargs="+", choices=sorted(ARMS), default=["shipped", "eps-target", "official-shifts"])
    parser.add_argument("--steps", type=int, default=1200, help="training steps per arm")
    parser.add_argument("--n", type=int, default=300, help="held-out one-shot examples per horizon")
    parser.add_argument("--horizons", type=int, nargs="+", default=[4, 8])
    parser.add_argument("--results-dir", default="runs", help="the arms train under <results-dir>/recipe-<arm>")
    parser.add_argument("--eval-data", default=VALIDATION_WORLD,
                        help="the world each arm's one-shot quality is scored on (default: the validation world)")
    parser.add_argument("--autoencoder", default=None,
                        help="whose latents the arms train on (default: the config's; the shipped "
                             "checkpoints/embedded-ti/autoencoder.pt has the same encoder)")
    parser.add_argument("--out", default="docs/results/recipe.json")  # a choice record, beside the other validation runs
    args = parser.parse_args(argv)
    if "shipped" not in args.arms:
        parser.error("the shipped arm is the baseline every other arm is compared with")
    base = load_config(args.config)
    if args.autoencoder:
        base["autoencoder"] = args.autoencoder
    data = parse_config(base, WorldModelConfig).data
    root = Path(data.root)
    load = MachineLoad()
    settings = EvalSettings(horizons=tuple(args.horizons), n_one_shot=args.n, shuffle_horizon=args.horizons[0])
    test, mean_img = scored_split_and_mean_frame(args.eval_data, root, data.image_size)
    retrieval = Oracle(args.eval_data, data.image_size) if Oracle.available(args.eval_data) else None
    arms, books = {}, {}
    for arm in args.arms:
        config = arm_config(base, arm, args.steps, args.results_dir)
        latest = train(config)
        wm = WorldModel.from_checkpoint(latest, precision="auto")
        start = time.time()
        one_shot = evaluate_one_shot(wm, test, mean_img, settings, retrieval, progress=True)
        one_shot.pop("_examples")
        books[arm] = one_shot.pop("_books")
        arms[arm] = {"overrides": ARMS[arm], "training": arm_training(latest.parent.parent, config["train"]["log_every"]),
                     "eval_seconds": round(time.time() - start, 1), "one_shot": one_shot}
        print(arm, {k: {m: round(v[f"model_{m}"], 3) for m in METRICS} for k, v in one_shot.items()
                    if k.startswith("k")}, one_shot.get("shuffled_actions"))
    for arm, result in arms.items():  # the same examples in the same order for every arm: paired differences
        result["delta_vs_shipped"] = {
            f"k{k}": {m: paired_difference(book.get("model", m), books["shipped"][k].get("model", m)).as_json()
                      for m in METRICS}
            for k, book in books[arm].items()}
    result = {"config": args.config, "autoencoder": base["autoencoder"], "steps_per_arm": args.steps,
              "eval": {"data": args.eval_data, "n": args.n, "horizons": args.horizons,
              "sampler": f"{settings.sampler}{settings.steps}", "seed": settings.seed},
              "arms": arms, "machine_load": load.stop()}
    print(f"wrote {write_result(args.out, result)}")


if __name__ == "__main__":
    main()
