"""`nwm eval --meter`: the hallucination meter's calibration on a split (nwm.evaluation.meter).

On the validation world it chooses the meter's settings (S, the spread, the flag's threshold, the curve from spread
to expected error) and can write them for the explorer (``--meter-calibration FILE``); on any other data,
``--meter-against RECORD`` scores that record's choices there, as the explorer applies them."""
from __future__ import annotations

import json
from pathlib import Path

CALIBRATION_KEYS = ("samples", "spread", "threshold", "worst_rmse", "edges", "expected_psnr", "expected_rmse",
                    "spread_means")


def add_meter_args(p) -> None:
    p.add_argument("--meter", action="store_true",
                   help="measure the hallucination meter instead: does the spread of S samples predict the error "
                        "(writes meter.json and meter_examples.png)")
    p.add_argument("--meter-rollouts", type=int, default=96, help="--meter: rollouts of 8 (the page's)")
    p.add_argument("--meter-one-shot", type=int, default=96, help="--meter: one-shot examples (k 1, 4, 8)")
    p.add_argument("--meter-against", default=None,
                   help="--meter: a validation world's meter.json; score its choices here instead of choosing")
    p.add_argument("--meter-calibration", default=None,
                   help="--meter: write the chosen settings as the explorer's calibration file (validation only)")


def run_meter(args, wm, data) -> int:
    from nwm.evaluation import meter
    from nwm.evaluation.provenance import provenance
    from nwm.evaluate_cli import weight_files
    from nwm.fileio import atomic_write_bytes
    if args.meter_against and args.meter_calibration:
        raise SystemExit("--meter-calibration writes a validation world's own choices: drop --meter-against")
    settings = meter.MeterSettings(n_one_shot=args.meter_one_shot, n_rollouts=args.meter_rollouts,
                                   sampler=args.sampler, steps=args.sampler_steps)
    split = data.open_split("test", image_size=wm.autoencoder.image_size, preload=True)
    record = meter.measure(wm, split, settings)
    against = json.loads(Path(args.meter_against).read_text()) if args.meter_against else None
    chosen = against["chosen"] if against else meter.choose(record)
    out = {"protocol": "the hallucination meter (docs/meter.md): spread of S samples against the error of sample 0",
           "model": wm.name, "sampler": f"{settings.sampler}{settings.steps}",
           "settings": {k: v for k, v in settings.__dict__.items() if k != "extra"},
           "protocols": {p: {k: v for k, v in record[p].items() if not k.startswith("_")} for p in meter.PROTOCOLS},
           "chosen": chosen, "chosen_on": against["world"] if against else "here",
           "scored": meter.score_against(record, chosen)}
    book = record["rollouts"]["_book"]
    missed = meter.confident_and_wrong(book, chosen["samples"], chosen["spread"], chosen["threshold"],
                                       chosen["worst_rmse"])
    out["examples"] = {"missed": [_frame(book, i, chosen) for i in missed]}
    out["provenance"] = provenance(weight_files(args), data.root)
    out["world"] = out["provenance"]["dataset"]
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    meter.examples_png(out_dir / "meter_examples.png", book, missed, chosen["samples"])
    atomic_write_bytes(out_dir / "meter.json", json.dumps(out, indent=1).encode())
    if args.meter_calibration:
        write_calibration(args.meter_calibration, out, out_dir / "meter.json")
    print(format_meter(out))
    print(f"wrote {out_dir / 'meter.json'} and {out_dir / 'meter_examples.png'}")
    return 0


def _frame(book, i: int, chosen: dict) -> dict:
    spread, rmse, psnr = book.arrays(chosen["samples"], chosen["spread"])
    return {"frame": int(i), "step": int(book.horizon[i]), "rmse": round(float(rmse[i]), 3),
            "psnr": round(float(psnr[i]), 2), "spread": round(float(spread[i]), 4)}


def write_calibration(path, record: dict, source: Path) -> None:
    """The explorer's calibration: the chosen settings, what they were measured on and the record behind them."""
    from nwm.fileio import atomic_write_bytes
    world = record["world"] or {}
    if world.get("world") != "validation":
        raise SystemExit(f"--meter-calibration: {world.get('path')} is not a validation world (dataset seed "
                         f"{world.get('dataset_seed')}); choose the meter's settings on one (nwm world make --seed 7)")
    calibration = {**{k: record["chosen"][k] for k in CALIBRATION_KEYS}, "model": record["model"],
                   "sampler": record["sampler"], "rollout_steps": record["settings"]["rollout_steps"],
                   "calibrated_on": f"the validation world (dataset seed {world['dataset_seed']}, held-out maps): "
                                    f"rollouts of {record['settings']['rollout_steps']} at {record['sampler']}",
                   "record": str(source)}
    atomic_write_bytes(Path(path), json.dumps(calibration, indent=1).encode())


def format_meter(out: dict) -> str:
    c = out["chosen"]
    lines = [f"meter: S = {c['samples']}, spread {c['spread']}, flag at >= {c['threshold']} (chosen {out['chosen_on']})"]
    for protocol, scored in out["scored"].items():
        cal = scored["calibration"]
        gap = scored["against_validation_curve"]["mean_abs_gap_db"]
        lines.append(f"  {protocol:9s} n {cal['n']:4d}  Spearman {cal['spearman']['value']:.2f} "
                     f"[{cal['spearman']['lo']:.2f}, {cal['spearman']['hi']:.2f}]  within step "
                     f"{cal['spearman_within_horizon']['mean']:.2f}  AUROC {cal['auroc_worst_quarter']['value']:.2f} "
                     f"[{cal['auroc_worst_quarter']['lo']:.2f}, {cal['auroc_worst_quarter']['hi']:.2f}]  in-image "
                     f"{cal['within_image_correlation']['mean']:.2f}  curve gap {gap} dB")
    return "\n".join(lines)
