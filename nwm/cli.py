"""The ``nwm`` command: doctor, train, ship, ship-policy, rollout, eval, plan, rank, world.

Each command registers its own subparser beside its handler (``add_<command>_command(subparsers)``,
setting ``func`` to a function of the parsed arguments that returns an exit status); ``main`` only
collects them.
"""
from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

from nwm.checkpoints import CheckpointError
from nwm.data.trajectory_folder import DataConfigError, MissingFrame
from nwm.data_cli import add_data_commands
from nwm.doctor_cli import add_doctor_command
from nwm.evaluate_cli import add_eval_command, add_rollout_command
from nwm.navigate_cli import add_navigate_command
from nwm.planning_cli import add_plan_command, add_rank_command
from nwm.train.config import ConfigError
from nwm.train_cli import add_ship_command, add_ship_goal_distance_command, add_ship_policy_command, add_train_command
from nwm.worlds_cli import add_world_commands

# In the order `nwm --help` lists them.
COMMANDS = (add_doctor_command, add_data_commands, add_train_command, add_ship_command, add_ship_policy_command,
            add_ship_goal_distance_command, add_rollout_command, add_eval_command, add_plan_command, add_rank_command, add_navigate_command,
            add_world_commands)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="nwm", description="Navigation World Models: model, world, explorer.")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for add_command in COMMANDS:
        add_command(subparsers)
    # Commands of packages built on nwm (`nwm serve` from `server`) register through an entry point, so
    # nwm never imports them (dependencies point one way: server -> nwm).
    for command in entry_points(group="nwm.commands"):
        command.load()(subparsers)
    args = parser.parse_args(argv)
    try:
        return args.func(args) or 0
    # a file or a config the user named cannot be used: its sentence, not a traceback
    except (CheckpointError, ConfigError, DataConfigError, MissingFrame) as e:
        print(f"nwm {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
