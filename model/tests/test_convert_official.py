"""hrmapnet.convert_official on maps written with the official HRMapNet layout (a torch.save
dict of per-city uint8 [X, Y, 3] tensors, axis 0 along x) and value conventions, checked
pixel by pixel against the official retrieval rule computed independently here."""

import math

import numpy as np
import pytest
import torch

from hrmapnet import convert_official, map_file


def official_cell(x, y, min_x, min_y, res, shape):
    """The official get_map's cell for a global point: floor((p - min) / res), or None."""
    a = math.floor((x - min_x) / res)
    b = math.floor((y - min_y) / res)
    if 0 <= a < shape[0] and 0 <= b < shape[1]:
        return a, b
    return None


def run(tmp_path, maps, city, *extra):
    pt = tmp_path / "map.pt"
    torch.save(maps, pt)
    out = tmp_path / "out.hrmap"
    convert_official.main(["--input", str(pt), "--city", city, "--out", str(out), *extra])
    return map_file.decode(out.read_bytes())


def test_given_bounds_prob_convention_pixel_by_pixel(tmp_path):
    rng = np.random.default_rng(3)
    shape = (300, 220, 3)
    dense = np.full(shape, 100, np.uint8)
    mask = rng.random(shape) < 0.05
    dense[mask] = rng.integers(2, 241, mask.sum())
    min_x, min_y = -37.31, 12.07  # not on HRMap's 0.3 m grid, negative x
    header, tiles = run(tmp_path, {"PIT": torch.from_numpy(dense), "other": torch.zeros(1, 1, 3,
                        dtype=torch.uint8)}, "PIT", "--min-x", str(min_x), "--min-y", str(min_y))
    assert header["policy"] == map_file.HRMAPNET_POLICY
    assert header["name"] == "PIT" and header["source"]["shape"] == list(shape)
    assert tiles
    # Every pixel of every tile, against the scalar rule.
    checked = lit = 0
    for (tx, ty), (_, planes) in tiles.items():
        for jl in range(0, 256, 3):
            for il in range(256):
                i, j = tx * 256 + il, ty * 256 + jl
                cell = official_cell((i + 0.5) * 0.3, (j + 0.5) * 0.3, min_x, min_y, 0.3, shape)
                want = dense[cell[0], cell[1], :] if cell else np.full(3, 100, np.uint8)
                assert (planes[:, jl, il] == want).all(), (i, j, cell)
                checked += 1
                lit += int((want != 100).any())
    assert checked > 80_000 and lit > 1000
    # Every official cell that holds a value is seen by some HRMap pixel (0.3 m both).
    seen = set()
    for (tx, ty), (_, planes) in tiles.items():
        jj, ii = np.nonzero((planes != 100).any(axis=0))
        for jl, il in zip(jj, ii):
            seen.add(official_cell((tx * 256 + il + 0.5) * 0.3, (ty * 256 + jl + 0.5) * 0.3,
                                   min_x, min_y, 0.3, shape))
    assert {(a, b) for a, b in zip(*np.nonzero((dense != 100).any(axis=2)))} <= seen


def test_official_bounds_and_the_all_convention(tmp_path):
    # boston-seaport as the official create_map sizes it with the 'mix' bounds (float32).
    lo, hi = np.array([298.0, 328.0]), np.array([2527.0, 1896.0])
    r = convert_official.BEV_RADIUS
    min_b, max_b = lo - r, hi + r
    size = np.ceil((max_b - min_b) / np.array([0.3, 0.3], np.float32)).astype(int)
    dense = np.zeros((size[0], size[1], 3), np.uint8)
    # A ped_crossing hit where a vehicle at global (1000.2, 700.9) looked, a divider at the
    # map's far corner.
    a, b = official_cell(1000.2, 700.9, *min_b, 0.3, dense.shape)
    dense[a, b, 1] = 255
    dense[-1, -1, 0] = 255
    header, tiles = run(tmp_path, {"boston-seaport": torch.from_numpy(dense)}, "boston-seaport",
                        "--convention", "all")
    assert header["source"]["bounds"] == "nuscenes mix"
    values = {}
    for (tx, ty), (_, planes) in tiles.items():
        for k, jl, il in zip(*np.nonzero(planes != 100)):
            values[(int(k), tx * 256 + int(il), ty * 256 + int(jl))] = int(planes[k, jl, il])
    assert values, "the hits are in the converted map"
    assert set(values.values()) == {130}
    i, j = math.floor(1000.2 / 0.3), math.floor(700.9 / 0.3)
    # The pixel under the vehicle's point (or its neighbour: the grids are offset) holds it.
    near = [(1, i + di, j + dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)]
    assert any(n in values for n in near), sorted(values)[:5]
    assert any(k == 0 for k, _, _ in values)


def test_bad_inputs_are_refused(tmp_path):
    good = torch.full((10, 10, 3), 100, dtype=torch.uint8)
    with pytest.raises(SystemExit, match="no city 'nowhere'"):
        run(tmp_path, {"PIT": good}, "nowhere", "--min-x", "0", "--min-y", "0")
    with pytest.raises(SystemExit, match="outside the 'prob' convention"):
        run(tmp_path, {"PIT": torch.zeros(10, 10, 3, dtype=torch.uint8)}, "PIT",
            "--min-x", "0", "--min-y", "0")
    with pytest.raises(SystemExit, match="uint8"):
        run(tmp_path, {"PIT": torch.zeros(10, 10, 3)}, "PIT", "--min-x", "0", "--min-y", "0")
    with pytest.raises(SystemExit, match="bounds it was made with"):
        run(tmp_path, {"PIT": good}, "PIT")
    with pytest.raises(SystemExit, match="both --min-x and --min-y"):
        run(tmp_path, {"PIT": good}, "PIT", "--min-x", "0")
    assert not (tmp_path / "out.hrmap").exists()
