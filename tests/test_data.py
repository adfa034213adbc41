"""Image transforms, restricted unpickling and the datasets, on a small NoMaD-format folder."""
import math
import pickle

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from nwm.data import actions
from nwm.data import datasets as D
from nwm.data.trajectory_folder import (UnsafePickleError, safe_load_pickle, write_data_config,
                                        write_traj_names, write_trajectory)
from nwm.data.transforms import (center_crop_aspect, images_to_tensor, notebook_transform, official_transform,
                                 resize, tensor_to_images, to_tensor, to_uint8)
from nwm.planning import navigation_set as N

torch.set_num_threads(1)

SPACING = 0.25  # metres per waypoint-spacing unit (the data config's value)
SPEED = 0.3  # metres per frame actually travelled, so that actions are not trivially 1 unit per frame
LENGTH = 40
TURN = 0.1  # radians per frame on the arcs
SIZE = 32  # image_size of the datasets under test


# ----------------------------------------------------------------------------------------------- images

def test_uint8_round_trip_is_exact_and_maps_to_minus_one_one():
    image = np.arange(256 * 3, dtype=np.int64).reshape(16, 16, 3) % 256
    image = image.astype(np.uint8)
    t = to_tensor(image)
    assert t.shape == (3, 16, 16) and t.dtype == torch.float32
    assert t.min() == -1.0 and t.max() == 1.0
    assert t[0, 0, 0] == -1.0 and t[:, 5, 5].tolist() == pytest.approx([(v / 255 - 0.5) / 0.5 for v in image[5, 5]])
    np.testing.assert_array_equal(to_uint8(t), image)
    batch = np.stack([image, image[::-1]])
    np.testing.assert_array_equal(tensor_to_images(images_to_tensor(batch)), batch)
    np.testing.assert_array_equal(images_to_tensor(list(batch)), images_to_tensor(batch))
    assert to_uint8(torch.full((3, 2, 2), 7.0)).max() == 255  # out-of-range values are clipped
    with pytest.raises(ValueError, match="uint8"):
        to_tensor(image.astype(np.float32))


def test_official_transform_crops_to_four_thirds_then_squashes():
    # 320x240 is already 4:3: nothing is cropped; a marked top-left quadrant stays the top-left quadrant
    image = np.zeros((240, 320, 3), np.uint8)
    image[:120, :160] = (255, 0, 0)
    out = official_transform(image, 64)
    assert out.shape == (64, 64, 3) and out.dtype == np.uint8
    assert (out[:31, :31, 0] == 255).all() and (out[33:, :, 0] == 0).all() and (out[:, 33:, 0] == 0).all()
    # wider than 4:3: the width is cropped to h*4/3 around the centre, the marked side bands go
    wide = np.full((240, 400, 3), 128, np.uint8)
    wide[:, :40] = wide[:, 360:] = (0, 255, 0)
    np.testing.assert_array_equal(center_crop_aspect(wide), wide[:, 40:360])
    assert not (official_transform(wide, 64)[..., 1] > 200).any()
    assert (notebook_transform(wide, 64)[:, 0, 1] > 200).all()  # the notebook variant does not crop
    # square (or taller): the height is cropped to w*3/4
    square = np.zeros((240, 240, 3), np.uint8)
    square[:30] = 255
    np.testing.assert_array_equal(center_crop_aspect(square), square[30:210])
    assert official_transform(square, 48).max() == 0
    # 160x120 (NoMaD's default size) is enlarged to the target
    assert official_transform(np.zeros((120, 160, 3), np.uint8), 224).shape == (224, 224, 3)


def test_resize_averages_when_shrinking():
    image = np.zeros((8, 8, 3), np.uint8)
    image[::4, ::4] = 255  # one white pixel per 4x4 block: area averaging gives 255/16
    out = resize(image, 2)
    assert out.shape == (2, 2, 3) and np.all(np.abs(out.astype(int) - 16) <= 1)
    assert resize(image, (4, 2)).shape == (4, 2, 3)


# ------------------------------------------------------------------------------------ restricted pickles

class _Exploit:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        import os
        return os.system, (f"touch {self.path}",)


def test_restricted_unpickler_refuses_objects_before_running_anything(tmp_path):
    marker = tmp_path / "pwned"
    payload = pickle.dumps({"position": np.zeros((2, 2)), "yaw": _Exploit(marker)})
    with pytest.raises(UnsafePickleError, match="system"):
        safe_load_pickle(payload)
    assert not marker.exists()
    path = tmp_path / "traj_data.pkl"
    path.write_bytes(pickle.dumps([_Exploit(marker)]))
    with pytest.raises(UnsafePickleError):
        safe_load_pickle(path)
    assert not marker.exists()


def test_restricted_unpickler_accepts_data():
    data = {"position": np.arange(6.0).reshape(3, 2), "yaw": np.zeros((3, 1), np.float32),
            "names": ["a", ("b", np.int64(3), 2.5)], "n": np.float64(1.5), "ok": True, "none": None}
    loaded = safe_load_pickle(pickle.dumps(data))
    np.testing.assert_array_equal(loaded["position"], data["position"])
    assert loaded["yaw"].dtype == np.float32 and loaded["yaw"].shape == (3, 1)
    assert loaded["names"] == ["a", ("b", 3, 2.5)] and loaded["n"] == 1.5 and loaded["ok"] is True


# ------------------------------------------------------------------------------ a NoMaD-format dataset

def straight_poses(x0, y0, heading):
    t = np.arange(LENGTH)[:, None]
    xy = np.array([x0, y0]) + SPEED * t * [math.cos(heading), math.sin(heading)]
    return np.concatenate([xy, np.full((LENGTH, 1), heading)], 1)


def arc_poses(x0, y0, heading, turn):
    # constant curvature: radius SPEED / |turn|, heading advancing by ``turn`` per frame
    phi = turn * np.arange(LENGTH)
    radius = SPEED / turn
    x = x0 + radius * (np.sin(heading + phi) - math.sin(heading))
    y = y0 - radius * (np.cos(heading + phi) - math.cos(heading))
    return np.stack([x, y, np.angle(np.exp(1j * (heading + phi)))], 1)


TRAJECTORIES = {
    "straight_a": straight_poses(1.0, 2.0, 0.3),
    "straight_b": straight_poses(-4.0, 0.5, -2.0),
    "turn_left": arc_poses(0.0, 0.0, 1.0, TURN),
    "turn_right": arc_poses(3.0, -1.0, -0.5, -TURN),
}
NAMES = list(TRAJECTORIES)


def frame_image(traj_index, t, rng):
    # 160x120 like NoMaD's default processing; R encodes the frame index, G the trajectory, B is noise
    image = np.empty((120, 160, 3), np.uint8)
    image[..., 0] = 5 * t
    image[..., 1] = 60 * traj_index
    image[..., 2] = rng.integers(100, 156, (120, 160))
    return image


def frame_ids(images):
    """Frame index and trajectory index encoded in image tensors (..., 3, S, S)."""
    pixels = (images + 1) * 127.5
    return ((pixels[..., 0, :, :].mean((-2, -1)) / 5).round().long(),
            (pixels[..., 1, :, :].mean((-2, -1)) / 60).round().long())


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy")
    rng = np.random.default_rng(0)
    for i, (name, poses) in enumerate(TRAJECTORIES.items()):
        frames = np.stack([frame_image(i, t, rng) for t in range(LENGTH)])
        write_trajectory(root, name, frames, poses)
        # NoMaD's files carry yaw as (T, 1)
        data = {"position": poses[:, :2], "yaw": poses[:, 2:3]}
        (root / name / "traj_data.pkl").write_bytes(pickle.dumps(data))
    split_dir = root / "splits" / "test"
    split_dir.mkdir(parents=True)
    write_traj_names(split_dir, NAMES)
    write_traj_names(split_dir, NAMES[:2], "rollout_traj_names.txt")
    write_data_config(root / "data_config.yaml", "toy", SPACING)
    return root


@pytest.fixture(scope="module")
def split(folder):
    return D.TrajectorySplit.open(folder, folder / "splits" / "test", dataset_name="toy",
                                  data_config=folder / "data_config.yaml", image_size=SIZE, preload=True,
                                  progress=False)


def normalised(dx_units, dy_units):
    """The reference's min-max formulas, written out independently of actions.py."""
    return (dx_units + 2.5) / 7.5 * 2 - 1, (dy_units + 4) / 8 * 2 - 1


def expected_action(name, offset):
    """Hand-computed action from the pose at t to the pose at t + offset (same for every t)."""
    if name.startswith("straight"):
        dx, dy, dyaw = SPEED * offset, 0.0, 0.0
    else:
        turn = TURN if name == "turn_left" else -TURN
        radius = SPEED / turn
        dyaw = turn * offset
        dx, dy = radius * math.sin(dyaw), radius * (1 - math.cos(dyaw))
    return (*normalised(dx / SPACING, dy / SPACING), math.remainder(dyaw, 2 * math.pi))


def test_split_reads_nomad_format(folder, split):
    assert split.names == NAMES and split.spacing == SPACING
    for name, poses in TRAJECTORIES.items():
        np.testing.assert_allclose(split.poses[name], poses, atol=1e-12)
    assert split.frames.preloaded and split.frames.nbytes == 4 * LENGTH * SIZE * SIZE * 3
    lazy = D.TrajectorySplit(folder, NAMES, SPACING, image_size=SIZE)
    assert not lazy.frames.preloaded
    np.testing.assert_array_equal(lazy.frames.frames("turn_left", [0, 7, 39]),
                                  split.frames.frames("turn_left", [0, 7, 39]))
    rollout = D.TrajectorySplit.open(folder, folder / "splits" / "test", names_file="rollout_traj_names.txt",
                                     dataset_name="recon", image_size=SIZE)
    assert rollout.names == NAMES[:2] and rollout.spacing == D.OFFICIAL_WAYPOINT_SPACING["recon"] == 0.25


def test_split_configuration_errors(folder, tmp_path):
    with pytest.raises(FileNotFoundError, match="names file"):
        D.TrajectorySplit.open(folder, tmp_path, metric_waypoint_spacing=0.25)
    with pytest.raises(ValueError, match="metric_waypoint_spacing"):
        D.TrajectorySplit.open(folder, folder / "splits" / "test", dataset_name="unknown")
    bad = tmp_path / "data_config.yaml"
    bad.write_text("toy:\n  metric_waypoint_spacing: 0.5\n  image_transform: resize\n"
                   "  action_stats: {min: [-1, -1], max: [1, 1]}\n")
    with pytest.raises(ValueError, match="action_stats"):
        D.TrajectorySplit.open(folder, folder / "splits" / "test", data_config=bad)
    bad.write_text("toy:\n  metric_waypoint_spacing: 0.5\n  image_transform: resize\n")
    ok = D.TrajectorySplit.open(folder, folder / "splits" / "test", data_config=bad)
    assert ok.spacing == 0.5 and ok.frames.transform == "resize"
    assert D.OFFICIAL_WAYPOINT_SPACING == {"recon": 0.25, "scand": 0.38, "tartan_drive": 0.72,
                                           "go_stanford": 0.12, "sacson": 0.255}


def test_training_dataset_items(split):
    ds = D.TrainingDataset(split, context_size=4, len_traj_pred=8, min_offset=-8, max_offset=8, seed=0)
    assert len(ds) == 4 * len(range(3, LENGTH - 8))
    seen = set()
    for index in range(len(ds)):
        item = ds[index]
        name, curr = item["traj_name"], item["curr_time"]
        offsets = item["offsets"]
        low, high = max(-8, -curr), min(8, LENGTH - curr - 1)
        assert ds.offset_range(index) == (low, high)
        assert offsets.shape == (4,) and ((offsets >= low) & (offsets <= high)).all()
        seen.update(offsets.tolist())
        assert item["context"].shape == (4, 3, SIZE, SIZE) and item["targets"].shape == (4, 3, SIZE, SIZE)
        frame, traj = frame_ids(item["context"])
        assert frame.tolist() == list(range(curr - 3, curr + 1)) and (traj == NAMES.index(name)).all()
        frame, _ = frame_ids(item["targets"])
        assert frame.tolist() == (curr + offsets).tolist()
        expected = torch.tensor([expected_action(name, int(k)) for k in offsets], dtype=torch.float32)
        torch.testing.assert_close(item["actions"], expected, atol=1e-5, rtol=0)
        torch.testing.assert_close(item["rel_t"], offsets.float() / 128)
        np.testing.assert_allclose(item["context_poses"], TRAJECTORIES[name][curr - 3:curr + 1])
        np.testing.assert_allclose(item["target_poses"], TRAJECTORIES[name][curr + offsets.numpy()])
    assert seen == set(range(-8, 9))  # negative offsets, 0 and the extremes are all drawn


def test_training_offsets_stop_at_the_trajectory_ends(split):
    ds = D.TrainingDataset(split, len_traj_pred=2, min_offset=-16, max_offset=16, seed=0)
    currs = [ds[i]["curr_time"] for i in range(len(ds)) if ds[i]["traj_name"] == "turn_left"]
    assert currs == list(range(3, LENGTH - 2))  # at least len_traj_pred future frames
    for index in range(len(ds)):
        curr = ds[index]["curr_time"]
        assert ds.offset_range(index) == (max(-16, -curr), min(16, LENGTH - 1 - curr))
    assert ds.offset_range(len(ds) - 1) == (-16, 2)


def test_training_dataset_randomness(split):
    ds = D.TrainingDataset(split, len_traj_pred=16, min_offset=1, max_offset=16, seed=3)
    first = [ds[i]["offsets"] for i in range(20)]
    assert all(torch.equal(a, ds[i]["offsets"]) for i, a in enumerate(first))  # deterministic per item
    assert all(((o >= 1) & (o <= 16)).all() for o in first)  # 0 and the past are excluded
    ds.set_epoch(1)
    assert not all(torch.equal(a, ds[i]["offsets"]) for i, a in enumerate(first))
    unseeded = D.TrainingDataset(split, len_traj_pred=16, min_offset=1, max_offset=16)
    torch.manual_seed(0)
    a = torch.stack([unseeded[i]["offsets"] for i in range(20)])
    torch.manual_seed(0)
    b = torch.stack([unseeded[i]["offsets"] for i in range(20)])
    assert torch.equal(a, b)  # follows torch's (worker) RNG
    with pytest.raises(ValueError, match="out of reach"):
        D.TrainingDataset(split, len_traj_pred=8, min_offset=12, max_offset=16)
    with pytest.raises(ValueError, match="longer than"):
        D.TrainingDataset(split, len_traj_pred=LENGTH)


def test_training_dataset_pinned_offset(split):
    ds = D.TrainingDataset(split, len_traj_pred=8, min_offset=1, max_offset=8, goals_per_obs=4, seed=0,
                           pinned_offset=8)
    offsets = torch.stack([ds[i]["offsets"] for i in range(len(ds))])
    assert (offsets[:, 0] == 8).all()  # the planners' horizon in every window
    assert ((offsets[:, 1:] >= 1) & (offsets[:, 1:] <= 8)).all() and len(offsets[:, 1:].unique()) == 8
    with pytest.raises(ValueError, match="outside"):
        D.TrainingDataset(split, len_traj_pred=8, min_offset=1, max_offset=8, pinned_offset=9)


def test_training_batches_collate(split):
    ds = D.TrainingDataset(split, len_traj_pred=8, min_offset=1, max_offset=8, stride=4, seed=0)
    assert len(ds) == 4 * len(range(3, LENGTH - 8, 4))
    batch = next(iter(DataLoader(ds, batch_size=5, shuffle=False)))
    assert batch["context"].shape == (5, 4, 3, SIZE, SIZE) and batch["targets"].shape == (5, 4, 3, SIZE, SIZE)
    assert batch["actions"].shape == (5, 4, 3) and batch["rel_t"].shape == (5, 4)
    assert batch["context_poses"].shape == (5, 4, 3) and batch["target_poses"].shape == (5, 4, 3)
    assert batch["curr_time"].tolist() == [3, 7, 11, 15, 19] and len(batch["traj_name"]) == 5


def test_eval_index_building_and_subsampling(split):
    index = D.build_eval_index(split, 8)
    assert [e.curr_time for e in index if e.traj_name == "straight_a"] == [3, 11, 19, 27]
    assert all(e.curr_time % 8 == 3 and e.curr_time + 8 < LENGTH for e in index)
    # the last example may use the last frame, not beyond: 35 + 4 = 39 is the last frame
    assert max(e.curr_time for e in D.build_eval_index(split, 4)) == 35
    assert max(e.curr_time for e in D.build_eval_index(split, 5)) == 27
    subset = D.subsample(index, 5, seed=1)
    assert len(subset) == 5 and subset == D.subsample(index, 5, seed=1)
    assert subset == sorted(subset, key=index.index) and set(subset) <= set(index)
    assert D.subsample(index, 5, seed=2) != subset
    assert D.subsample(index, 100) == index


def test_time_eval_dataset(split):
    ds = D.TimeEvalDataset(split, horizons=(1, 2, 4, 8), n=6, seed=0)
    assert len(ds) == 6
    for item in ds:
        name, curr = item["traj_name"], item["curr_time"]
        assert item["targets"].shape == (4, 3, SIZE, SIZE) and item["actions"].shape == (4, 3)
        assert frame_ids(item["targets"])[0].tolist() == [curr + k for k in (1, 2, 4, 8)]
        assert frame_ids(item["context"])[0].tolist() == list(range(curr - 3, curr + 1))
        expected = torch.tensor([expected_action(name, k) for k in (1, 2, 4, 8)], dtype=torch.float32)
        torch.testing.assert_close(item["actions"], expected, atol=1e-5, rtol=0)
        torch.testing.assert_close(item["rel_t"], torch.tensor([1, 2, 4, 8]) / 128)
        assert item["horizons"].tolist() == [1, 2, 4, 8]


def test_time_eval_default_horizons_need_long_trajectories(split):
    with pytest.raises(ValueError, match="empty"):
        D.TimeEvalDataset(split)  # 64-frame horizon, 40-frame trajectories


def test_rollout_eval_dataset_actions_and_official_deltas(split):
    ds = D.RolloutEvalDataset(split, fps=1, steps=4, official_deltas=True, n=None)
    assert ds.stride == 4 and len(ds) == 4 * len(range(3, LENGTH - 16, 8))
    for item in ds:
        name, curr = item["traj_name"], item["curr_time"]
        assert frame_ids(item["targets"])[0].tolist() == [curr + 4 * i for i in range(1, 5)]
        # every step of these constant-curvature paths is the same 4-frame relative motion
        expected = torch.tensor([expected_action(name, 4)] * 4, dtype=torch.float32)
        torch.testing.assert_close(item["actions"], expected, atol=1e-5, rtol=0)
        torch.testing.assert_close(item["rel_t"], torch.full((4,), 4 / 128))
        np.testing.assert_allclose(item["target_poses"], TRAJECTORIES[name][curr + 4 * np.arange(1, 5)])
        # every frame's metric step, composed from the start pose, walks the true path frame by frame
        assert item["frame_steps"].shape == (16, 3)
        walked = actions.integrate(torch.from_numpy(TRAJECTORIES[name][curr:curr + 1]).float(), item["frame_steps"][None])[0]
        true = torch.from_numpy(TRAJECTORIES[name][curr + 1:curr + 17]).float()
        torch.testing.assert_close(walked[:, :2], true[:, :2], atol=1e-4, rtol=0)
        torch.testing.assert_close(actions.wrap_angle(walked[:, 2] - true[:, 2]), torch.zeros(16), atol=1e-4, rtol=0)
        # the official deltas: their running sums are the cumulative normalised actions
        cumulative = torch.tensor([expected_action(name, 4 * i) for i in range(1, 5)], dtype=torch.float32)
        torch.testing.assert_close(item["official_deltas"].cumsum(0), cumulative, atol=1e-5, rtol=0)
    straight = next(item for item in ds if item["traj_name"] == "straight_a")
    units = 4 * SPEED / SPACING  # 4.8 spacing units per step
    assert straight["official_deltas"][0, 0].item() == pytest.approx((units + 2.5) / 7.5 * 2 - 1, abs=1e-5)
    # later steps lose the affine offset: 2 * units / 7.5 instead of the training-convention value
    assert straight["official_deltas"][1:, 0].tolist() == pytest.approx([2 * units / 7.5] * 3, abs=1e-5)
    assert straight["actions"][1:, 0].tolist() == pytest.approx([(units + 2.5) / 7.5 * 2 - 1] * 3, abs=1e-5)
    assert "official_deltas" not in D.RolloutEvalDataset(split, fps=4, steps=8, n=2)[0]
    assert D.RolloutEvalDataset(split, fps=4, steps=8, n=2).stride == 1
    with pytest.raises(ValueError, match="fps"):
        D.RolloutEvalDataset(split, fps=3)


def test_planning_eval_keeps_the_least_forward_predictable(split):
    candidates = D.build_eval_index(split, 8, goal_offsets=(8, 8))
    turning = [e for e in candidates if e.traj_name.startswith("turn")]
    ds = N.PlanningEvalDataset(split, n=len(turning))
    assert ds.index == turning
    few = N.least_forward_predictable(split, candidates, 3)
    assert len(few) == 3 and set(few) <= set(turning)
    item = ds[0]
    curr = item["curr_time"]
    assert item["goal"].shape == (3, SIZE, SIZE) and frame_ids(item["goal"])[0] == curr + 8
    assert item["forward_error"] > 0.5
    every = N.PlanningEvalDataset(split, n=None)
    straight = next(item for item in every if item["traj_name"] == "straight_b")
    units = SPEED / SPACING
    expected = np.stack([units * np.arange(1, 9), np.zeros(8), np.zeros(8)], 1)
    np.testing.assert_allclose(straight["gt_waypoints"], expected, atol=1e-9)
    np.testing.assert_allclose(straight["gt_steps"], np.tile([units, 0, 0], (8, 1)), atol=1e-9)
    np.testing.assert_allclose(straight["goal_pose"], expected[-1], atol=1e-9)
    assert straight["forward_error"] == pytest.approx(0, abs=1e-9)
    turn = next(item for item in every if item["traj_name"] == "turn_right")
    dyaw = -TURN * np.arange(1, 9)
    radius = SPEED / -TURN / SPACING
    np.testing.assert_allclose(turn["gt_waypoints"],
                               np.stack([radius * np.sin(dyaw), radius * (1 - np.cos(dyaw)), dyaw], 1), atol=1e-9)
    np.testing.assert_allclose(turn["gt_steps"][:, 2], -TURN, atol=1e-9)


def test_forward_prediction_error():
    straight = np.stack([np.arange(1.0, 9), np.zeros(8), np.zeros(8)], 1)
    assert N.forward_prediction_error(straight) == 0
    sideways = np.stack([np.zeros(8), np.arange(1.0, 9), np.zeros(8)], 1)  # same path length, 90 degrees off
    assert N.forward_prediction_error(sideways) == pytest.approx(math.sqrt(2) * math.sqrt(np.mean(np.arange(1, 9) ** 2)))


def test_official_predefined_index_pickle(split, tmp_path):
    path = tmp_path / "time.pkl"
    # the official files: a plain list of tuples, numbers possibly numpy scalars
    path.write_bytes(pickle.dumps([("turn_left", np.int64(11), -8, 8), ("straight_b", 3, np.int64(1), 8)]))
    index = D.load_eval_index(path)
    assert index == [D.EvalEntry("turn_left", 11, -8, 8), D.EvalEntry("straight_b", 3, 1, 8)]
    assert all(type(e.curr_time) is int for e in index)
    ds = D.TimeEvalDataset(split, index, horizons=(2, 8))
    assert [item["curr_time"] for item in ds] == [11, 3]
    with pytest.raises(ValueError, match="has 40 frames"):
        D.TimeEvalDataset(split, [D.EvalEntry("turn_left", 35, 1, 8)], horizons=(8,))
    with pytest.raises(ValueError, match="not in the split"):
        D.TimeEvalDataset(split, [D.EvalEntry("elsewhere", 3, 1, 8)], horizons=(8,))
    (tmp_path / "bad.pkl").write_bytes(pickle.dumps({"not": "a list"}))
    with pytest.raises(ValueError, match="not an eval index"):
        D.load_eval_index(tmp_path / "bad.pkl")
