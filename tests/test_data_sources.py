"""A user's own dataset: the data config's layouts, the four data options (DataSource), `nwm data check` and
`nwm data splits`, on tiny datasets in the official layout (official_layout.py) and the project's own."""
import json
import math
import pickle

import numpy as np
import pytest
import yaml

from nwm.cli import main
from nwm.data.check import check_data
from nwm.data.source import DataSource
from nwm.data.trajectory_folder import DataConfigError, read_data_config, read_traj_names, write_traj_names
from nwm.train.common import open_split
from nwm.train.config import DataConfig
from official_layout import NAME, OFFICIAL_CONFIG, SPACING, arc, write_official_dataset


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    return write_official_dataset(tmp_path_factory.mktemp("official"))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    out = tmp_path_factory.mktemp("world")
    assert main(["world", "make", "--out", str(out), "--families", "maze", "--maps", "1", "--test-maps", "1",
                 "--trajectories", "2", "--steps", "12", "--size", "16", "--supersample", "1", "--no-progress"]) == 0
    return out


def options(base, **changes):
    """The four data options of the official-layout dataset under ``base`` (data folder first)."""
    values = {"data": base / "datasets" / NAME, "splits": base / "data_splits" / NAME, "dataset": NAME,
              "data_config": base / "config" / "data_config.yaml", **changes}
    return [values["data"], values["splits"], values["dataset"], values["data_config"]]


def check_args(base, **changes):
    data, splits, dataset, data_config = options(base, **changes)
    args = ["data", "check", str(data)]
    for flag, value in (("--splits", splits), ("--dataset", dataset), ("--data-config", data_config)):
        if value is not None:
            args += [flag, str(value)]
    return args


# ----------------------------------------------------------------------------------------- data config

def test_the_official_config_gives_each_dataset_its_section_with_the_shared_action_stats(tmp_path):
    path = tmp_path / "data_config.yaml"
    config = {**OFFICIAL_CONFIG, "scand": {"metric_waypoint_spacing": 0.38, "action_stats": {"min": [0, 0],
                                                                                             "max": [1, 1]}}}
    path.write_text(yaml.safe_dump(config))
    assert read_data_config(path, NAME) == {"action_stats": OFFICIAL_CONFIG["action_stats"],
                                            "metric_waypoint_spacing": SPACING}
    assert read_data_config(path, "scand")["action_stats"] == {"min": [0, 0], "max": [1, 1]}  # its own wins
    with pytest.raises(DataConfigError) as error:
        read_data_config(path)
    assert str(error.value) == (f"{path} has datasets ['mybot', 'recon', 'scand'] (top-level keys action_stats are "
                                "shared settings, not datasets); name one with --dataset (data.dataset_name in a "
                                "training config)")
    with pytest.raises(DataConfigError, match=r"dataset 'go_stanford' is not in .* it has datasets \['mybot', "
                                              r"'recon', 'scand'\] \(top-level keys action_stats are shared"):
        read_data_config(path, "go_stanford")
    path.write_text(yaml.safe_dump({**OFFICIAL_CONFIG, "recon": 0.25}))
    with pytest.raises(DataConfigError, match="dataset 'recon' must be a section"):
        read_data_config(path, "recon")


def test_one_dataset_files_need_no_name(tmp_path, world):
    assert read_data_config(world / "data_config.yaml")["metric_waypoint_spacing"] == 0.25  # the project's own
    flat = tmp_path / "flat.yaml"  # one dataset's settings at the top: what the first message refused
    flat.write_text(yaml.safe_dump({"action_stats": OFFICIAL_CONFIG["action_stats"], "metric_waypoint_spacing": 0.3}))
    assert read_data_config(flat)["metric_waypoint_spacing"] == 0.3
    shared_only = tmp_path / "shared.yaml"
    shared_only.write_text(yaml.safe_dump({"action_stats": OFFICIAL_CONFIG["action_stats"]}))
    with pytest.raises(DataConfigError, match="has no dataset section .*action_stats are shared"):
        read_data_config(shared_only)
    shared_only.write_text("- just\n- a list\n")
    with pytest.raises(DataConfigError, match="must be a mapping"):
        read_data_config(shared_only)
    shared_only.write_text("recon: {metric_waypoint_spacing: 0.25\n")
    with pytest.raises(DataConfigError, match="is not valid YAML"):
        read_data_config(shared_only)


# ------------------------------------------------------------------------------------------ DataSource

def test_data_source_defaults_and_errors(official, world, tmp_path):
    source = DataSource.from_options(*options(official))
    assert source.settings()["metric_waypoint_spacing"] == SPACING
    assert read_traj_names(source.split_dir("test")) == [f"{NAME}_run00", f"{NAME}_run01"]
    own = DataSource.from_options(world)
    assert (own.splits, own.data_config, own.dataset_name) == (world / "splits", world / "data_config.yaml", None)
    assert own.open_split("test", image_size=16, progress=False).frames.transform == "resize"
    with pytest.raises(FileNotFoundError, match="the data folder .*nowhere does not exist"):
        DataSource.from_options(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="the data config .*missing.yaml does not exist"):
        DataSource.from_options(world, data_config=tmp_path / "missing.yaml")
    nested = DataSource.from_options(*options(official, splits=official / "data_splits"))
    with pytest.raises(FileNotFoundError, match=r"holds the splits of datasets \['mybot'\]: name one folder with "
                                                r"--splits .*data_splits/mybot"):
        nested.split_dir("train")
    no_config = DataSource.from_options(*options(official, dataset="recon", data_config=None))
    assert no_config.data_config is None and no_config.open_split("train", progress=False).spacing == 0.25


def test_training_configs_locate_data_with_the_same_four_options(official, world):
    data, splits, dataset, data_config = options(official)
    config = DataConfig(root=str(data), splits=str(splits), dataset_name=dataset, data_config=str(data_config),
                        image_size=16)
    split = open_split(config, "train", preload=False)
    assert split.spacing == SPACING and len(split.names) == 4 and split.frames.transform == "official"
    # The project's own layout needs the data folder only; an explicit split folder still wins.
    assert len(open_split(DataConfig(root=str(world), image_size=16), "train", preload=False).names) == 2
    explicit = DataConfig(root=str(data), data_config=str(data_config), dataset_name=dataset, image_size=16,
                          test_split=str(splits / "train"))
    assert open_split(explicit, "test", preload=False).names == split.names


# -------------------------------------------------------------------------------------------- checking

def test_check_reports_the_official_layout(official, capsys):
    assert main(check_args(official)) == 0
    text = capsys.readouterr().out
    assert "trajectories:  6, 144 frames" in text and "40x30 (6)" in text and text.rstrip().endswith("ok")
    assert main(check_args(official) + ["--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["problems"] == [] and report["config_spacing"] == SPACING
    assert report["measured_spacing"] == pytest.approx(SPACING) and report["heading_cos"] > 0.99
    assert [(s["name"], s["count"], s["missing"]) for s in report["splits"]] == [("train", 4, []), ("test", 2, [])]
    assert main(check_args(official, dataset=None)) == 1  # three datasets in the config, none named
    assert "name one with --dataset" in capsys.readouterr().out


def test_check_reports_the_project_layout(world, capsys):
    assert main(["data", "check", str(world)]) == 0
    text = capsys.readouterr().out
    assert "trajectories:  4, 48 frames" in text and "16x16 (4)" in text and "train 2, test 2" in text


def _copy_with_poses(official, tmp_path, change, only=None):
    """A copy of the official dataset's data folder whose poses ``change`` rewrote (in the trajectories named in
    ``only``; default every one)."""
    import shutil
    data = tmp_path / "data"
    shutil.copytree(official / "datasets" / NAME, data)
    for folder in sorted(data.iterdir()):
        poses = arc(24, 0.0)
        poses = change(poses) if only is None or folder.name in only else poses
        (folder / "traj_data.pkl").write_bytes(pickle.dumps({"position": poses[:, :2], "yaw": poses[:, 2]}))
    return data


@pytest.mark.parametrize("change, expected", [
    (lambda p: np.c_[p[:, :2], p[:, 2] - math.pi / 2], "about 90 degrees away from its heading"),
    (lambda p: np.c_[p[:, :2], np.degrees(p[:, 2]) + 360], "beyond 2 pi: it may be in degrees"),
    (lambda p: np.c_[p[:, :2] * 3, p[:, 2]], "median 0.6 m per frame but metric_waypoint_spacing is 0.2"),
    # 1.2x: what a generator's mean step (stops counted) against the median moving step came to
    (lambda p: np.c_[p[:, :2] * 1.2, p[:, 2]], "(1.20x, more than 10% off): actions are divided by the spacing, so "
                                               "set it to 0.24, the median moving step"),
])
def test_check_warns_of_wrong_yaw_conventions_and_spacing(official, tmp_path, change, expected):
    report = check_data(DataSource.from_options(*options(official, data=_copy_with_poses(official, tmp_path, change))))
    assert report.ok and [p.level for p in report.problems] == ["warning"] * len(report.problems)
    assert any(expected in p.message for p in report.problems), report.problems


FLIP = lambda p: np.c_[p[:, :2], p[:, 2] + math.pi]   # noqa: E731  (yaw off by 180 degrees)


def test_check_names_the_trajectories_that_move_against_their_heading(official, tmp_path, capsys):
    """A median over every step hides a few flipped trajectories (2 of 6 here, 5 of 120 in a user's data)."""
    flipped = [f"{NAME}_run01", f"{NAME}_run04"]
    data = _copy_with_poses(official, tmp_path, FLIP, only=flipped)
    report = check_data(DataSource.from_options(*options(official, data=data)))
    assert report.ok and report.heading_cos > 0.99 and report.against_heading == flipped
    assert [p.message for p in report.problems if "against" in p.message] == [
        f"2 of 6 trajectories move against their heading (yaw off by 180 degrees, or driven backwards): "
        f"{', '.join(flipped)}; fix or leave them out of the splits"]


def test_check_fails_when_most_steps_move_against_their_heading(official, tmp_path, capsys):
    data = _copy_with_poses(official, tmp_path, FLIP)
    assert main(check_args(official, data=data)) == 1
    text = capsys.readouterr().out
    assert "error: the robot moves against its heading in 100% of its moving steps" in text
    assert "in 6 of 6 trajectories" in text and text.rstrip().endswith("1 error(s)")


def test_check_warns_when_the_official_crop_would_cut_the_frames(official, tmp_path):
    """Square frames under the official transform (no image_transform in the data config) lose a quarter to the
    4:3 crop and are stretched; with image_transform: resize, or 4:3 frames, nothing is said."""
    import shutil

    import cv2
    data = tmp_path / "data"
    shutil.copytree(official / "datasets" / NAME, data)
    for frame in data.glob("*/*.jpg"):
        cv2.imwrite(str(frame), np.zeros((40, 40, 3), np.uint8))
    square = check_data(DataSource.from_options(*options(official, data=data)))
    assert square.image_transform == "official" and square.image_sizes == {"40x40": 6}
    assert any(p.message.startswith("frames of 40x40 are not 4:3") and "cutting 25% of 40x40" in p.message
               and "image_transform: resize" in p.message for p in square.problems), square.problems
    config = yaml.safe_load((official / "config" / "data_config.yaml").read_text())
    config[NAME]["image_transform"] = "resize"
    resized = tmp_path / "data_config.yaml"
    resized.write_text(yaml.safe_dump(config))
    report = check_data(DataSource.from_options(*options(official, data=data, data_config=resized)))
    assert report.image_transform == "resize" and not [p for p in report.problems if "4:3" in p.message]
    four_three = check_data(DataSource.from_options(*options(official)))
    assert not [p for p in four_three.problems if "4:3" in p.message]


def test_check_finds_split_and_file_problems(official, tmp_path, capsys):
    import shutil
    data, splits, dataset, data_config = options(official)
    broken = tmp_path / "data"
    shutil.copytree(data, broken)
    shutil.copytree(splits, tmp_path / "splits")
    write_traj_names(tmp_path / "splits" / "train", [f"{NAME}_run02", f"{NAME}_run03", "gone_run"])
    (broken / f"{NAME}_run05" / "7.jpg").unlink()
    (broken / f"{NAME}_run04" / "traj_data.pkl").write_bytes(b"not a pickle")
    args = ["data", "check", str(broken), "--splits", str(tmp_path / "splits"), "--dataset", dataset,
            "--data-config", str(data_config)]
    assert main(args) == 1
    text = capsys.readouterr().out
    assert "error: unreadable traj_data.pkl in mybot_run04" in text
    assert "error: trajectories without a frame <i>.jpg for every pose: mybot_run05" in text
    assert "error: the train split lists trajectories that are not in" in text and "gone_run" in text
    assert "warning: trajectories on disk in no split: mybot_run05" in text and "3 error(s)" in text


# ---------------------------------------------------------------------------------------------- splits

def test_splits_writes_a_seeded_random_split_and_keeps_existing_ones(official, tmp_path, capsys):
    data = official / "datasets" / NAME
    out = tmp_path / "data_splits" / NAME
    assert main(["data", "splits", str(data), "--splits", str(out), "--test-fraction", "0.3", "--seed", "1"]) == 0
    capsys.readouterr()
    train, test = read_traj_names(out / "train"), read_traj_names(out / "test")
    assert len(test) == 2 and sorted(train + test) == sorted(p.name for p in data.iterdir())
    assert main(["data", "splits", str(data), "--splits", str(out)]) == 0   # kept: a rerun of the recipe is normal
    assert capsys.readouterr().out.startswith("kept: ") and read_traj_names(out / "test") == test
    assert main(["data", "splits", str(data), "--splits", str(out), "--seed", "1", "--test-fraction", "0.3",
                 "--overwrite"]) == 0
    assert read_traj_names(out / "test") == test  # the seed decides
    assert main(["data", "check", str(data), "--splits", str(out), "--dataset", NAME, "--data-config",
                 str(official / "config" / "data_config.yaml")]) == 0
