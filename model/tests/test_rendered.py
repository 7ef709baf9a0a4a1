"""The rendered data-set reader against the layout of docs/DESIGN.md, on a set written here
in that layout (the Rust end-to-end tests check that ``hrmap render`` writes it)."""

import json
import os

import numpy as np
import pytest
import torch

from hrmapnet.data.rendered import RenderedDataset


def write_set(d, n=3, cams=2, h=4, w=6, fmt="hrmap-render-v1"):
    os.makedirs(d, exist_ok=True)
    images = np.arange(n * cams * 3 * h * w, dtype=np.int64).reshape(n, cams, 3, h, w) % 256
    np.save(os.path.join(d, "images.npy"), images.astype(np.uint8))
    np.save(os.path.join(d, "ego2img.npy"), np.tile(np.eye(4, dtype=np.float32), (n, cams, 1, 1)))
    with open(os.path.join(d, "poses.csv"), "w") as f:
        f.write("timestamp_ns,x_m,y_m,yaw_rad\n")
        for i in range(n):
            f.write(f"{i * 100_000_000},{10.0 + i},-5.5,0.25\n")
    frames = [
        {
            "index": i,
            "timestamp_ns": i * 100_000_000,
            "elements": [
                {"class": "divider", "points_ego_m": [[0.0, 1.0], [5.0, 1.0]]},
                {"class": "ped_crossing", "points_ego_m": [[1.0, -2.0], [1.0, 2.0], [3.0, 2.0], [3.0, -2.0]]},
            ],
        }
        for i in range(n)
    ]
    with open(os.path.join(d, "gt.json"), "w") as f:
        json.dump({"frames": frames}, f)
    meta = {"format": fmt, "source": "test", "frames": n, "image_shape": [3, h, w]}
    with open(os.path.join(d, "meta.json"), "w") as f:
        json.dump(meta, f)


def test_frames_read_as_the_evaluation_reads_them(tmp_path):
    write_set(tmp_path / "a")
    write_set(tmp_path / "b", n=2)
    data = RenderedDataset([tmp_path / "a", tmp_path / "b"])
    assert len(data) == 5
    f = data[1]
    assert f["images"].shape == (2, 3, 4, 6)
    assert float(f["images"].max()) <= 1.0
    # Frame 1, camera 0, channel 0, row 0, column 1: element 2 * 3 * 4 * 6 + 1 of the ramp.
    assert f["images"][0, 0, 0, 1] == pytest.approx(145 / 255)
    assert f["ego2img"].shape == (2, 4, 4)
    assert f["pose"] == (11.0, -5.5, 0.25)
    assert [c for c, _ in f["gt"]] == [0, 1]
    assert f["gt"][1][1].shape == (4, 2)
    assert data[4]["pose"] == (11.0, -5.5, 0.25)


def test_a_broken_set_is_refused_by_name(tmp_path):
    write_set(tmp_path / "old", fmt="something-else")
    with pytest.raises(ValueError, match="format"):
        RenderedDataset(tmp_path / "old")
    write_set(tmp_path / "short")
    with open(tmp_path / "short" / "poses.csv", "a") as f:
        f.write("1,2,3,4\n")
    with pytest.raises(ValueError, match="poses.csv has 4 rows for 3 frames"):
        RenderedDataset(tmp_path / "short")
    write_set(tmp_path / "two", cams=2)
    write_set(tmp_path / "six", cams=6)
    with pytest.raises(ValueError, match="cameras"):
        RenderedDataset([tmp_path / "two", tmp_path / "six"])
    with pytest.raises(ValueError, match="no rendered data set"):
        RenderedDataset([])


def test_one_training_epoch_runs_on_rendered_frames_with_the_global_map(tmp_path):
    from hrmapnet.data.train_nuscenes import train_rendered

    write_set(tmp_path / "w", n=2, cams=2, h=32, w=64)
    # The second frame's window holds nothing: every query is a negative.
    with open(tmp_path / "w" / "gt.json") as f:
        gt = json.load(f)
    gt["frames"][1]["elements"] = []
    with open(tmp_path / "w" / "gt.json", "w") as f:
        json.dump(gt, f)
    model, maps = train_rendered("tiny", [tmp_path / "w"], epochs=1, log_every=0, overrides={"image_h": 32, "image_w": 64})
    assert set(maps.maps) == {"test"}
    assert all(torch.isfinite(p).all() for p in model.parameters())
    with pytest.raises(ValueError, match="config tiny takes"):
        train_rendered("tiny", [tmp_path / "w"], epochs=1, log_every=0)
