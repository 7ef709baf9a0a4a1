"""Converts a global map built by the official HRMapNet code into an HRMap map file that
`hrmap map import` loads as a map of the `hrmapnet` policy.

    python -m hrmapnet.convert_official --input MAP.pt --city NAME --out FILE
        [--dataset nuscenes|av2] [--bounds mix|train|val | --min-x X --min-y Y] [--res 0.3]
        [--convention prob|all]

The official map (projects/mmdet3d_plugin/hrmap/global_map.py of the HRMapNet release) is the
`torch.save` of a dict: city name -> dense uint8 tensor [X, Y, 3], axis 0 along global x,
axis 1 along global y, channels divider, ped_crossing, boundary. Cell (a, b) covers
[min_x + a*res, min_x + (a+1)*res) x [min_y + b*res, ...), where (min_x, min_y) is the city's
lower bound the map was made with: the official code's per-city table of the split's ego
positions, less the BEV radius (sqrt(60^2 + 30^2) / 2 m on nuScenes, 5 times that on AV2).
A map saved by the official code uses the 'mix' bounds (nuScenes); pass --min-x/--min-y for
any other.

Values: with the official evaluation setting (fuse_method 'prob', the default here) cells
start at 100 and stay in [2, 240], the hrmapnet policy's own convention, so they are copied
unchanged. With 'all' (the training setting: 0 or 255), 255 becomes 130 (one sighting under
the hrmapnet policy) and 0 the initial 100.

HRMap's pixel (i, j) (0.3 m, global frame) takes the official cell under its centre
((i + 0.5) * 0.3, (j + 0.5) * 0.3), nearest cell as the official retrieval does; pixels
outside the official bounds stay at the initial value, and tiles holding only it are left out
(absent tiles read as the initial value).
"""

import argparse
import math
import os
import sys

import numpy as np

from . import map_file

# The official code's city bounds (the ego positions of each split), before the BEV radius.
BOUNDS = {
    "nuscenes": {
        "train": {
            "singapore-onenorth": ((118.0, 419.0), (1232.0, 1777.0)),
            "boston-seaport": ((298.0, 328.0), (2527.0, 1896.0)),
            "singapore-queenstown": ((347.0, 862.0), (2685.0, 3298.0)),
            "singapore-hollandvillage": ((442.0, 902.0), (2490.0, 2839.0)),
        },
        "val": {
            "singapore-onenorth": ((118.0, 409.0), (1232.0, 1732.0)),
            "boston-seaport": ((411.0, 554.0), (2368.0, 1720.0)),
            "singapore-queenstown": ((524.0, 870.0), (2043.0, 3334.0)),
            "singapore-hollandvillage": ((608.0, 2006.0), (2460.0, 2836.0)),
        },
        "mix": {
            "singapore-onenorth": ((118.0, 409.0), (1232.0, 1777.0)),
            "boston-seaport": ((298.0, 328.0), (2527.0, 1896.0)),
            "singapore-queenstown": ((347.0, 862.0), (2685.0, 3334.0)),
            "singapore-hollandvillage": ((442.0, 902.0), (2490.0, 2839.0)),
        },
    },
    "av2": {
        "train": {
            "WDC": ((2327.78751629, 25.76974403), (6951.32050819, 4510.96637507)),
            "MIA": ((-1086.92985063, -464.15366362), (6817.02338386, 4301.35442342)),
            "PAO": ((-2225.36229607, -309.44287914), (1646.099298, 2371.23617712)),
            "PIT": ((695.66044791, -443.89844576), (7371.45409948, 3314.83461676)),
            "ATX": ((589.98724063, -2444.36667873), (3923.01840213, -1161.67712224)),
            "DTW": ((-6111.0784155, 628.12019426), (11126.80825267, 6045.01530619)),
        },
        "val": {
            "WDC": ((1664.20793519, 344.29333819), (6383.48765357, 4320.74293797)),
            "MIA": ((-885.96340492, 257.79835061), (6708.79270643, 4295.23306249)),
            "PAO": ((-3050.01628955, -18.25448306), (654.02351246, 2988.66862304)),
            "PIT": ((715.98981458, -136.13570664), (7445.46486881, 3160.2406237)),
            "ATX": ((840.66655697, -2581.61138577), (3726.62166299, -1296.12914951)),
            "DTW": ((36.60503836, 2432.04117045), (10896.30840694, 6215.31771939)),
        },
    },
}
# sqrt(60^2 + 30^2) / 2: half the diagonal of the 60 x 30 m BEV window.
BEV_RADIUS = math.sqrt(60.0 ** 2 + 30.0 ** 2) / 2
INITIAL = 100


def city_lower_bound(dataset, bounds, city):
    """(min_x, min_y, max_x, max_y) of the official map of `city`."""
    try:
        (lo, hi) = BOUNDS[dataset][bounds][city]
    except KeyError:
        known = sorted(BOUNDS.get(dataset, {}).get(bounds, {}))
        raise SystemExit(f"error: no {dataset} '{bounds}' bounds for city '{city}' "
                         f"(known: {', '.join(known) or 'none'}); pass --min-x and --min-y")
    r = BEV_RADIUS * (5 if dataset == "av2" else 1)
    return lo[0] - r, lo[1] - r, hi[0] + r, hi[1] + r


def to_hrmapnet_values(dense, convention):
    """The official values as the hrmapnet policy's (a uint8 array of the same shape)."""
    if convention == "prob":
        bad = (dense < 2) | (dense > 240)
        if bad.any():
            a, b, k = np.argwhere(bad)[0]
            raise SystemExit(f"error: cell ({a}, {b}, {k}) holds {dense[a, b, k]}, outside the "
                             "'prob' convention's [2, 240]; is this a 'all' (0/255) map?")
        return dense
    if convention == "all":
        bad = (dense != 0) & (dense != 255)
        if bad.any():
            a, b, k = np.argwhere(bad)[0]
            raise SystemExit(f"error: cell ({a}, {b}, {k}) holds {dense[a, b, k]}; the 'all' "
                             "convention has only 0 and 255")
        return np.where(dense == 255, np.uint8(130), np.uint8(INITIAL)).astype(np.uint8)
    raise SystemExit(f"error: unknown convention {convention}")


def convert(dense, min_x, min_y, res):
    """{(tx, ty): planes [3, 256, 256]} of HRMap tiles from the official [X, Y, 3] array (already
    in the hrmapnet convention) whose cell (0, 0) starts at (min_x, min_y)."""
    nx, ny, _ = dense.shape
    max_x, max_y = min_x + nx * res, min_y + ny * res
    i0, i1 = math.floor(min_x / map_file.RES), math.floor(max_x / map_file.RES)
    j0, j1 = math.floor(min_y / map_file.RES), math.floor(max_y / map_file.RES)
    tiles = {}
    for ty in range(j0 // map_file.TILE, j1 // map_file.TILE + 1):
        for tx in range(i0 // map_file.TILE, i1 // map_file.TILE + 1):
            i = tx * map_file.TILE + np.arange(map_file.TILE)
            j = ty * map_file.TILE + np.arange(map_file.TILE)
            a = np.floor(((i + 0.5) * map_file.RES - min_x) / res).astype(np.int64)
            b = np.floor(((j + 0.5) * map_file.RES - min_y) / res).astype(np.int64)
            ok_a, ok_b = (a >= 0) & (a < nx), (b >= 0) & (b < ny)
            if not ok_a.any() or not ok_b.any():
                continue
            planes = np.full((3, map_file.TILE, map_file.TILE), INITIAL, np.uint8)
            ja, jb = np.nonzero(ok_a)[0], np.nonzero(ok_b)[0]
            # planes[k, jl, il] = dense[a[il], b[jl], k]
            block = dense[a[ja]][:, b[jb], :]  # [len(ja), len(jb), 3]
            planes[:, jb[:, None], ja[None, :]] = block.transpose(2, 1, 0)
            if (planes != INITIAL).any():
                tiles[(tx, ty)] = planes
    return tiles


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m hrmapnet.convert_official",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--input", required=True, help="the official map: a torch.save dict")
    p.add_argument("--city", required=True, help="the dict's key (e.g. boston-seaport, PIT)")
    p.add_argument("--out", required=True, help="the HRMap map file to write")
    p.add_argument("--name", help="the map's name in the file (default: the city)")
    p.add_argument("--dataset", choices=["nuscenes", "av2"],
                   help="default: av2 for the AV2 cities, else nuscenes")
    p.add_argument("--bounds", default=None, choices=["mix", "train", "val"],
                   help="the official bounds table the map was made with (default: mix on "
                        "nuScenes, train on AV2)")
    p.add_argument("--min-x", type=float, help="the map's lower x bound, metres")
    p.add_argument("--min-y", type=float, help="the map's lower y bound, metres")
    p.add_argument("--res", type=float, default=0.3, help="the official cell size, metres")
    p.add_argument("--convention", default="prob", choices=["prob", "all"])
    args = p.parse_args(argv)

    import torch

    try:
        maps = torch.load(args.input, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any load failure is the file's
        raise SystemExit(f"error: {args.input}: not a torch.save file of tensors: {e}")
    if not isinstance(maps, dict) or args.city not in maps:
        keys = ", ".join(sorted(map(str, maps))) if isinstance(maps, dict) else type(maps).__name__
        raise SystemExit(f"error: {args.input} has no city '{args.city}' (it has: {keys})")
    t = maps[args.city]
    if not isinstance(t, torch.Tensor) or t.dtype != torch.uint8 or t.dim() != 3 or t.shape[2] != 3:
        raise SystemExit(f"error: {args.input}['{args.city}'] is not a uint8 [X, Y, 3] tensor")
    dense = t.numpy()
    dataset = args.dataset or ("av2" if args.city in BOUNDS["av2"]["train"] else "nuscenes")
    if (args.min_x is None) != (args.min_y is None):
        raise SystemExit("error: pass both --min-x and --min-y, or neither")
    if args.min_x is not None:
        min_x, min_y = args.min_x, args.min_y
        source_bounds = "given"
    else:
        bounds = args.bounds or ("mix" if dataset == "nuscenes" else "train")
        min_x, min_y, max_x, max_y = city_lower_bound(dataset, bounds, args.city)
        want = (math.ceil((max_x - min_x) / args.res), math.ceil((max_y - min_y) / args.res))
        # The official code sizes the map in float32; allow its rounding to differ by a cell.
        if abs(want[0] - dense.shape[0]) > 1 or abs(want[1] - dense.shape[1]) > 1:
            raise SystemExit(f"error: the map is {dense.shape[0]} x {dense.shape[1]} cells but "
                             f"the {dataset} '{bounds}' bounds of {args.city} at {args.res} m make "
                             f"{want[0]} x {want[1]}: pass the bounds it was made with")
        source_bounds = f"{dataset} {bounds}"
    values = to_hrmapnet_values(dense, args.convention)
    tiles = convert(values, min_x, min_y, args.res)
    source = {"converted_by": "hrmapnet.convert_official", "input": os.path.basename(args.input),
              "city": args.city, "bounds": source_bounds, "min_x": min_x, "min_y": min_y,
              "res_m": args.res, "shape": list(dense.shape), "convention": args.convention}
    data = map_file.encode(args.name or args.city, map_file.HRMAPNET_POLICY,
                           {k: (1, v) for k, v in tiles.items()}, source)
    tmp = args.out + ".partial"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, args.out)
    print(f"wrote {args.out}: {len(tiles)} tiles of {args.city} ({dense.shape[0]} x "
          f"{dense.shape[1]} official cells from ({min_x:.3f}, {min_y:.3f}) m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
