"""tools/bullet_world.py writes a dataset in the official layout that the project's own reader accepts as is."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

from nwm.data.check import check_data
from nwm.data.source import DataSource
from nwm.data.trajectory_folder import read_poses, read_traj_names

ROOT = Path(__file__).resolve().parents[1]


def test_bullet_world_writes_the_official_layout_that_nwm_data_check_passes(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "tools" / "bullet_world.py"), "--out", str(tmp_path),
                    "--train-maps", "1", "--test-maps", "1", "--trajectories", "2", "--length", "14"],
                   check=True, capture_output=True)
    config = yaml.safe_load((tmp_path / "config" / "data_config.yaml").read_text())
    assert "action_stats" in config and {"recon", "bullet"} <= set(config)
    splits = tmp_path / "data_splits" / "bullet"
    train, test = read_traj_names(splits / "train"), read_traj_names(splits / "test")
    assert len(train) == len(test) == 2 and not set(train) & set(test)
    report = check_data(DataSource.from_options(tmp_path / "datasets" / "bullet", splits=splits, dataset="bullet",
                                                data_config=tmp_path / "config" / "data_config.yaml"))
    assert report.ok and not report.problems, report.problems
    assert abs(report.measured_spacing - report.config_spacing) < 0.05   # the robot drives the config's spacing
    assert report.heading_cos > 0.9                                       # ... along its yaw
    poses = read_poses(tmp_path / "datasets" / "bullet" / train[0])
    frames = sorted((tmp_path / "datasets" / "bullet" / train[0]).glob("*.jpg"))
    assert len(frames) == len(poses) == 14
    assert np.ptp(poses[:, :2], axis=0).max() > 1.0             # it moved
