"""`nwm data check` and `nwm data splits`: look at a trajectory-folder dataset before training on it, and split it.

:func:`add_data_args` adds the data options every command that takes data spells the same way (``--splits``,
``--dataset``, ``--data-config``, beside the command's own data folder argument), and :func:`data_source_from_args`
resolves them into a :class:`~nwm.data.source.DataSource`.
"""
from __future__ import annotations

import json
from dataclasses import asdict


def add_data_args(parser) -> None:
    """The options that locate a dataset beside its data folder (the command names that argument itself)."""
    parser.add_argument("--splits", default=None, metavar="DIR",
                        help="the folder holding train/ and test/ with traj_names.txt (default: <data>/splits; "
                             "the official repository's data_splits/<dataset>)")
    parser.add_argument("--dataset", default=None, metavar="NAME",
                        help="the dataset's section in the data config (needed when it has several, e.g. recon)")
    parser.add_argument("--data-config", default=None, metavar="FILE",
                        help="the data_config.yaml (default: <data>/data_config.yaml where it exists)")


def data_source_from_args(data, args):
    """The :class:`~nwm.data.source.DataSource` of data folder ``data`` and the options of :func:`add_data_args`."""
    from nwm.data.source import DataSource
    return DataSource.from_options(data, args.splits, args.dataset, args.data_config)


def add_data_commands(subparsers) -> None:
    """Add `data check` and `data splits` to an argparse subparsers object."""
    data = subparsers.add_parser("data", help="check a trajectory-folder dataset (NoMaD's format) or split it")
    commands = data.add_subparsers(dest="data_command", required=True)

    check = commands.add_parser("check", help="count trajectories and frames, measure spacing and yaw convention, "
                                              "check the splits; exit status 1 on errors")
    check.add_argument("data", metavar="DIR", help="the data folder: <traj>/<i>.jpg and <traj>/traj_data.pkl")
    add_data_args(check)
    check.add_argument("--json", action="store_true", help="print the report as JSON")
    check.set_defaults(func=run_data_check)

    splits = commands.add_parser("splits", help="split the trajectories at random into <splits>/{train,test}")
    splits.add_argument("data", metavar="DIR", help="the data folder: <traj>/<i>.jpg and <traj>/traj_data.pkl")
    splits.add_argument("--splits", default=None, metavar="DIR",
                        help="where to write train/ and test/ (default: <data>/splits)")
    splits.add_argument("--test-fraction", type=float, default=0.1, help="share of the trajectories kept for test")
    splits.add_argument("--seed", type=int, default=0, help="seed of the random split")
    splits.add_argument("--overwrite", action="store_true", help="replace existing traj_names.txt files")
    splits.set_defaults(func=run_data_splits)


def run_data_check(args) -> int:
    from nwm.data.check import check_data
    try:
        report = check_data(data_source_from_args(args.data, args))
    except FileNotFoundError as error:
        print(f"error: {error}")
        return 1
    if args.json:
        print(json.dumps({**asdict(report), "ok": report.ok}, default=str, indent=1))
    else:
        print("\n".join(report_lines(report)))
    return 0 if report.ok else 1


def report_lines(report) -> list[str]:
    """``nwm data check``'s text: what was found, then each problem."""
    source = report.source
    lines = [f"data folder:   {source.root}",
             f"data config:   {source.data_config or 'none (spacing from the official table by --dataset)'}"
             + (f", dataset {source.dataset_name}" if source.dataset_name else ""),
             f"trajectories:  {report.trajectories}, {report.frames} frames"
             + (" (per trajectory: min {}, median {}, max {})".format(*report.lengths) if report.lengths else ""),
             f"image sizes:   {', '.join(f'{size} ({n})' for size, n in report.image_sizes.items()) or 'none read'}"
             f" (first frame of {sum(report.image_sizes.values())} trajectories), image_transform "
             f"{report.image_transform or 'unknown'}"]
    if report.measured_spacing is not None:
        configured = f"{report.config_spacing:g}" if report.config_spacing is not None else "unknown"
        lines.append(f"spacing:       {report.measured_spacing:.3g} m per frame measured (median moving step: "
                     f"the rule for metric_waypoint_spacing), metric_waypoint_spacing {configured}")
    if report.heading_cos is not None:
        lines.append(f"heading:       median cos(travel, yaw) {report.heading_cos:+.2f} (+1 expected), "
                     f"travel {report.heading_offset_deg:+.0f} degrees from yaw on average; "
                     f"{len(report.against_heading)} trajectories against their heading")
    lines.append(f"splits:        {source.splits}: "
                 + (", ".join(f"{s.name} {s.count}" + (f" ({len(s.missing)} missing on disk)" if s.missing else "")
                              for s in report.splits) or "none")
                 + f"; {len(report.unsplit)} trajectories in no split")
    lines += [f"{p.level}: {p.message}" for p in report.problems]
    lines.append("ok" if report.ok else f"{sum(p.level == 'error' for p in report.problems)} error(s)")
    return lines


def run_data_splits(args) -> int:
    from nwm.data.source import DataSource
    try:
        source = DataSource.from_options(args.data, args.splits)
        counts = source.write_splits(args.test_fraction, args.seed, overwrite=args.overwrite)
    except FileExistsError as kept:   # splits already made: kept as they are, which is what a rerun wants
        print(f"kept: {kept}")
        return 0
    except (FileNotFoundError, ValueError) as error:
        print(f"error: {error}")
        return 1
    print(f"wrote {source.splits}/train ({counts['train']} trajectories) and {source.splits}/test "
          f"({counts['test']})")
    return 0
