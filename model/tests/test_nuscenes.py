"""The nuScenes reader on a small dataroot written here in the dataset's own format (tables,
JPEG images, a map expansion 1.3), the training-time global map, and one training epoch."""

import json
import math

import numpy as np
import pytest
import torch
from PIL import Image
from scipy.spatial.transform import Rotation

from hrmapnet.data.nuscenes import CAMERAS, NuScenesDataset
from hrmapnet.data.train_nuscenes import train_nuscenes
from hrmapnet.train_loop import frame_inputs, predictions_raster
from hrmapnet.global_map import GlobalMap

POSES = [(0.0, 0.0, 0.0), (5.0, 1.0, 0.1)]


def quat_wxyz(matrix):
    x, y, z, w = Rotation.from_matrix(matrix).as_quat()
    return [w, x, y, z]


def camera_rotation(yaw):
    """ego_from_cam for a camera looking along ego yaw (cam x right, y down, z forward)."""
    c, s = math.cos(yaw), math.sin(yaw)
    z_cam = [c, s, 0.0]
    x_cam = [s, -c, 0.0]
    y_cam = [0.0, 0.0, -1.0]
    return np.array([x_cam, y_cam, z_cam]).T


def write_dataroot(root):
    tables = {k: [] for k in ("scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor", "log")}
    tables["log"].append({"token": "log0", "location": "test-town"})
    channels = ("LIDAR_TOP",) + CAMERAS
    for i, ch in enumerate(channels):
        tables["sensor"].append({"token": f"sensor{i}", "channel": ch})
        yaw = [0.0, -1.0, 1.0, math.pi, 2.0, -2.0][i - 1] if i else 0.0
        tables["calibrated_sensor"].append(
            {
                "token": f"calib{i}",
                "sensor_token": f"sensor{i}",
                "translation": [1.5, 0.0, 1.6],
                "rotation": quat_wxyz(camera_rotation(yaw)) if i else [1.0, 0.0, 0.0, 0.0],
                "camera_intrinsic": [[50.0, 0, 32.0], [0, 50.0, 16.0], [0, 0, 1]] if i else [],
            }
        )
    (root / "samples").mkdir()
    for n, (x, y, yaw) in enumerate(POSES):
        tables["sample"].append(
            {
                "token": f"s{n}",
                "timestamp": 1_000_000 + n * 500_000,
                "scene_token": "scene0",
                "prev": f"s{n - 1}" if n else "",
                "next": f"s{n + 1}" if n + 1 < len(POSES) else "",
            }
        )
        tables["ego_pose"].append(
            {
                "token": f"ep{n}",
                "translation": [x, y, 0.0],
                "rotation": quat_wxyz(Rotation.from_euler("z", yaw).as_matrix()),
                "timestamp": 0,
            }
        )
        for i, ch in enumerate(channels):
            filename = f"samples/{ch}/f{n}.jpg"
            if i:
                (root / "samples" / ch).mkdir(exist_ok=True)
                Image.fromarray(np.full((32, 64, 3), 40 * i, np.uint8)).save(root / filename)
            tables["sample_data"].append(
                {
                    "token": f"sd{n}_{i}",
                    "sample_token": f"s{n}",
                    "ego_pose_token": f"ep{n}",
                    "calibrated_sensor_token": f"calib{i}",
                    "filename": filename,
                    "is_key_frame": True,
                }
            )
    tables["scene"].append({"token": "scene0", "name": "scene-0001", "log_token": "log0", "first_sample_token": "s0"})
    (root / "v1.0-mini").mkdir()
    for name, rows in tables.items():
        (root / "v1.0-mini" / f"{name}.json").write_text(json.dumps(rows))

    # A straight road along x (10 m wide), a lane divider on y = 0, a crossing at x in [10, 14].
    nodes = {}

    def node(x, y):
        t = f"n{len(nodes)}"
        nodes[t] = {"token": t, "x": x, "y": y}
        return t

    road = [node(-100, -5), node(100, -5), node(100, 5), node(-100, 5)]
    divider = [node(-100, 0), node(0, 0), node(100, 0)]
    crossing = [node(10, -5), node(14, -5), node(14, 5), node(10, 5)]
    expansion = {
        "version": "1.3",
        "node": list(nodes.values()),
        "line": [{"token": "l0", "node_tokens": divider}],
        "polygon": [
            {"token": "p0", "exterior_node_tokens": road, "holes": []},
            {"token": "p1", "exterior_node_tokens": crossing, "holes": []},
        ],
        "road_segment": [{"token": "rs0", "polygon_token": "p0"}],
        "lane": [],
        "lane_divider": [{"token": "ld0", "line_token": "l0"}],
        "road_divider": [],
        "ped_crossing": [{"token": "pc0", "polygon_token": "p1"}],
    }
    (root / "maps" / "expansion").mkdir(parents=True)
    (root / "maps" / "expansion" / "test-town.json").write_text(json.dumps(expansion))


@pytest.fixture
def dataroot(tmp_path):
    write_dataroot(tmp_path)
    return str(tmp_path)


def test_frames_images_calibration_and_gt(dataroot):
    ds = NuScenesDataset(dataroot, version="v1.0-mini", image_size=(32, 64))
    assert len(ds) == 2
    f = ds[0]
    assert f["images"].shape == (6, 3, 32, 64) and f["images"].max() <= 1.0
    assert f["location"] == "test-town" and f["scene"] == "scene-0001"
    # 10 m in front of the front camera (ego x = 11.5, at its height) lands on its image centre.
    p = f["ego2img"][0] @ torch.tensor([11.5, 0.0, 1.6, 1.0])
    assert torch.allclose(p[:2] / p[2], torch.tensor([32.0, 16.0]), atol=1e-4)
    gt = f["gt"]
    classes = sorted(c for c, _ in gt)
    assert classes == [0, 1, 2, 2]
    divider = next(p for c, p in gt if c == 0)
    assert np.allclose(sorted(divider[:, 0]), [-30, 0, 30]) and np.allclose(divider[:, 1], 0)
    crossing = next(p for c, p in gt if c == 1)
    assert len(crossing) == 4 and np.allclose(sorted(set(crossing[:, 0])), [10, 14])
    for c, p in gt:
        if c == 2:
            assert np.allclose(np.abs(p[:, 1]), 5) and np.allclose(sorted(p[:, 0])[::len(p) - 1], [-30, 30])

    # At the second pose (5, 1, yaw 0.1) the divider, back in map coordinates, is y = 0.
    f = ds[1]
    x, y, yaw = f["pose"]
    assert (x, y) == (5.0, 1.0) and abs(yaw - 0.1) < 1e-12
    divider = next(p for c, p in f["gt"] if c == 0)
    cs, sn = math.cos(yaw), math.sin(yaw)
    map_y = sn * divider[:, 0] + cs * divider[:, 1] + y
    assert np.allclose(map_y, 0.0, atol=1e-9)
    assert np.all(np.abs(divider[:, 0]) <= 30 + 1e-9) and np.all(np.abs(divider[:, 1]) <= 15 + 1e-9)


def test_a_missing_dataroot_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no nuScenes tables"):
        NuScenesDataset(str(tmp_path), version="v1.0-mini")


def test_the_global_map_follows_the_paper_rule():
    g = GlobalMap()
    raster = np.zeros((3, 200, 100), np.uint8)
    raster[0, 10:20, 40:60] = 1
    raster[1, 100, 50] = 1
    g.update(0.0, 0.0, 0.0, raster)
    assert np.array_equal(g.local_values(0.0, 0.0, 0.0), raster * 30)
    g.update(0.0, 0.0, 0.0, np.zeros_like(raster))
    assert np.array_equal(g.local_values(0.0, 0.0, 0.0), raster * 29)
    assert np.array_equal(g.local_map(0.0, 0.0, 0.0), raster.astype(np.float32))
    g.reset()
    assert g.local_values(0.0, 0.0, 0.0).max() == 0


def test_priors_come_from_the_global_map_and_predictions_feed_it(dataroot):
    from hrmapnet.config import get_config

    cfg = get_config("tiny", image_h=32, image_w=64)
    ds = NuScenesDataset(dataroot, version="v1.0-mini", image_size=(32, 64))
    frame = ds[0]
    g = GlobalMap()
    scores = torch.zeros(1, 2, 3)
    scores[0, 0, 0] = 0.9  # one confident divider along y = 0; the other query below 0.4
    points = torch.zeros(1, 2, 20, 2)
    points[0, 0, :, 0] = torch.linspace(-30, 30, 20)
    points[0, 1, :, 0] = torch.linspace(-30, 30, 20)
    points[0, 1, :, 1] = 5.0
    raster = predictions_raster(scores, points)
    assert raster[0].any(axis=0).nonzero()[0].tolist() == [48, 49, 50, 51] and raster[1:].sum() == 0
    g.update(*frame["pose"], raster)
    inputs = frame_inputs(frame, g.local_map(*frame["pose"]), cfg)
    assert torch.equal(inputs[2][0], torch.from_numpy(raster.astype(np.float32)))
    assert int(inputs[5].sum()) == int(raster[:, ::2, ::2].any(axis=0).sum())


def test_one_training_epoch_runs_with_the_global_map(dataroot):
    model, maps = train_nuscenes("tiny", dataroot, epochs=1, version="v1.0-mini", log_every=0, overrides={"image_h": 32, "image_w": 64})
    assert set(maps.maps) == {"test-town"}
    assert all(torch.isfinite(p).all() for p in model.parameters())
