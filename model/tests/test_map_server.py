"""The training-time map on a real ``hrmap-server`` (started here on loopback, on a temporary
SQLite file; the binary must be built: ``cargo build -p hrmap-server``): the gRPC round trip,
and two ``torchrun`` workers sharing one map."""

import base64
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hrmapnet.global_map import GlobalMap
from hrmapnet.map_server import PAPER_POLICY, LocalServer, MapServer, MapServerError, pack_raster

MODEL_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def server():
    s = LocalServer()
    yield s
    s.close()


def unpack(text):
    bits = np.unpackbits(np.frombuffer(base64.b64decode(text), dtype=np.uint8), bitorder="little")
    return bits[: 3 * 200 * 100].reshape(3, 200, 100)


def test_priors_read_back_what_was_uploaded_as_the_paper_rule_merges_it(server):
    client = MapServer(server.url)
    client.create_map("roundtrip")
    raster = np.zeros((3, 200, 100), np.uint8)
    raster[0, 20:30, 10:90] = 1
    raster[2, 150:152, :] = 1
    reference = GlobalMap(**PAPER_POLICY)
    poses = [(100.0, -40.0, 0.3), (101.5, -39.5, 0.31), (180.0, 20.0, -2.0)]
    for k, pose in enumerate(poses):
        seq = client.upload("roundtrip", "v", f"u{k}", 1000 + k, *pose, raster if k < 2 else np.zeros_like(raster))
        assert seq == k + 1
        reference.update(*pose, raster if k < 2 else np.zeros_like(raster))
    for pose in poses + [(90.0, -45.0, 1.0)]:
        assert np.array_equal(client.local_values("roundtrip", *pose), reference.local_values(*pose))
        assert np.array_equal(client.local_map("roundtrip", *pose), reference.local_map(*pose))
    assert client.local_map("roundtrip", *poses[0]).sum() > 0
    stored = client.all_tiles("roundtrip")
    assert stored and set(stored) <= set(reference.tiles)
    for key, tile in reference.tiles.items():
        assert np.array_equal(stored.get(key, np.zeros_like(tile)), tile), key
    with pytest.raises(MapServerError, match="NOT_FOUND"):
        client.local_map("no-such-map", 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"\[3, 200, 100\]"):
        pack_raster(np.zeros((3, 100, 200)))
    client.close()


def test_the_local_server_stops_and_leaves_nothing(tmp_path):
    s = LocalServer()
    d, proc = s.dir, s.proc
    MapServer(s.url).create_map("m")
    s.close()
    assert proc.poll() is not None
    assert not os.path.exists(d)


def write_drive(d, n=4, h=32, w=64):
    """A rendered set of one drive along +x, 1 m apart; only frame 0 sees a crossing."""
    from test_rendered import write_set

    write_set(d, n=n, cams=2, h=h, w=w)
    with open(os.path.join(d, "poses.csv"), "w") as f:
        f.write("timestamp_ns,x_m,y_m,yaw_rad\n")
        for i in range(n):
            f.write(f"{i * 100_000_000},{50.0 + i},7.0,0.0\n")
    frames = []
    for i in range(n):
        elements = [{"class": "divider", "points_ego_m": [[-20.0, 1.5 + 0.3 * i], [20.0, 1.5 + 0.3 * i]]}]
        if i == 0:
            elements.append({"class": "ped_crossing", "points_ego_m": [[10.0, -8.0], [10.0, 8.0], [14.0, 8.0], [14.0, -8.0]]})
        frames.append({"index": i, "trajectory": 0, "timestamp_ns": i * 100_000_000, "elements": elements})
    with open(os.path.join(d, "gt.json"), "w") as f:
        json.dump({"frames": frames}, f)


def test_two_workers_train_on_one_server_held_map(server, tmp_path):
    write_drive(tmp_path / "drive")
    trace = tmp_path / "trace.jsonl"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
        "-m", "hrmapnet.train", "--rendered", str(tmp_path / "drive"), "--config", "tiny",
        "--image-size", "32,64", "--epochs", "1", "--map-server", server.url, "--gt-map-prob", "1",
        "--trace", str(trace), "--threads", "1", "--log-every", "0", "--out", str(tmp_path / "w.pt"),
    ]
    run = subprocess.run(cmd, cwd=MODEL_DIR, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert (tmp_path / "w.pt").exists()
    records = [json.loads(line) for line in trace.read_text().splitlines()]
    assert sorted((r["step"], r["rank"]) for r in records) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    names = {r["map"] for r in records}
    assert len(names) == 1
    name = names.pop()
    by = {(r["step"], r["rank"]): r for r in records}
    # Worker A (rank 0) saw frame 0, the only one with the crossing, at step 0; worker B (rank 1)
    # reads its step-1 prior (frame 3) from the map every step-0 upload went into.
    a0, b0, b1 = by[(0, 0)], by[(0, 1)], by[(1, 1)]
    assert a0["pose"][0] == 50.0 and b0["pose"][0] == 51.0 and b1["pose"][0] == 53.0
    assert unpack(a0["upload"])[1].sum() > 0
    assert unpack(a0["prior"]).sum() == 0 and unpack(b0["prior"]).sum() == 0
    after_step0 = GlobalMap(**PAPER_POLICY)
    for r in sorted((a0, b0), key=lambda r: r["seq"]):
        after_step0.update(*r["pose"], unpack(r["upload"]))
    b1_prior = unpack(b1["prior"])
    assert np.array_equal(b1_prior, after_step0.local_map(*b1["pose"]).astype(np.uint8))
    assert b1_prior[1].sum() > 0, "worker B's prior lacks worker A's crossing"
    only_b = GlobalMap(**PAPER_POLICY)
    only_b.update(*b0["pose"], unpack(b0["upload"]))
    assert only_b.local_map(*b1["pose"])[1].sum() == 0
    # The server's map after the run is the merge of every upload, in commit order.
    merged = GlobalMap(**PAPER_POLICY)
    for r in sorted(records, key=lambda r: r["seq"]):
        merged.update(*r["pose"], unpack(r["upload"]))
    assert [r["seq"] for r in sorted(records, key=lambda r: r["seq"])] == [1, 2, 3, 4]
    stored = MapServer(server.url).all_tiles(name)
    assert stored and set(stored) <= set(merged.tiles)
    for key, tile in merged.tiles.items():
        assert np.array_equal(stored.get(key, np.zeros_like(tile)), tile), key


def test_bad_options_are_refused_before_training(monkeypatch, tmp_path):
    from hrmapnet.config import get_config
    from hrmapnet.train import main
    from hrmapnet.train_loop import train_with_map

    with pytest.raises(SystemExit):
        main(["--rendered", "x", "--gt-map-prob", "2"])
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(ValueError, match="only through a server"):
        train_with_map(get_config("tiny"), [], 1)
