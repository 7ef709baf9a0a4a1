"""Rendered data sets (``hrmap render``; layout normative in docs/DESIGN.md "Camera renderer
and rendered data sets") for training and evaluation: the images memory-mapped, frames in
file order, each as the nuScenes reader gives it (images ``[N_cam, 3, H, W]`` in ``[0, 1]``,
``ego2img``, the map-frame pose, and the GT ``[(class_id, points [N, 2] ego metres)]`` as
the evaluation reads it: a crossing's last point joins its first)."""

import csv
import json
import os

import numpy as np
import torch

CLASS_IDS = {"divider": 0, "ped_crossing": 1, "boundary": 2}
FORMAT = "hrmap-render-v1"


class RenderedDataset(torch.utils.data.Dataset):
    """The frames of one or more rendered data sets (``DIR/meta.json`` each), in order."""

    def __init__(self, dirs):
        if isinstance(dirs, (str, os.PathLike)):
            dirs = [dirs]
        if not dirs:
            raise ValueError("no rendered data set given")
        self.sets = []
        self.index = []
        for d in dirs:
            part = _RenderedSet(os.fspath(d))
            if self.sets and part.shape != self.sets[0].shape:
                raise ValueError(
                    f"{d}: cameras {part.shape} differ from {self.sets[0].dir}'s {self.sets[0].shape}"
                )
            self.index += [(len(self.sets), i) for i in range(len(part))]
            self.sets.append(part)

    def __len__(self):
        return len(self.index)

    def __getitem__(self, index):
        s, i = self.index[index]
        return self.sets[s].frame(i)

    def frame_location(self, index):
        """The map frame of a frame (its set's ``meta.json`` ``source``), without reading it."""
        return self.sets[self.index[index][0]].meta["source"]

    def drives(self):
        """The indices of each drive (a set's frames of one trajectory), in time order."""
        out, start = [], 0
        for part in self.sets:
            by_drive = {}
            for i, t in enumerate(part.trajectory):
                by_drive.setdefault(t, []).append(start + i)
            out += [by_drive[t] for t in sorted(by_drive)]
            start += len(part)
        return out


class _RenderedSet:
    def __init__(self, d):
        self.dir = d
        with open(os.path.join(d, "meta.json")) as f:
            self.meta = json.load(f)
        if self.meta.get("format") != FORMAT:
            raise ValueError(f"{d}: format {self.meta.get('format')!r}, expected {FORMAT!r}")
        self.images = np.load(os.path.join(d, "images.npy"), mmap_mode="r")
        self.ego2img = np.load(os.path.join(d, "ego2img.npy"), mmap_mode="r")
        n = int(self.meta["frames"])
        if self.images.dtype != np.uint8 or self.images.ndim != 5 or self.images.shape[0] != n:
            raise ValueError(f"{d}: images.npy is {self.images.dtype} {self.images.shape}, expected uint8 [{n}, N_cam, 3, H, W]")
        if self.ego2img.shape != (n, self.images.shape[1], 4, 4):
            raise ValueError(f"{d}: ego2img.npy is {self.ego2img.shape}, expected {(n, self.images.shape[1], 4, 4)}")
        with open(os.path.join(d, "poses.csv")) as f:
            rows = list(csv.DictReader(f))
        if len(rows) != n:
            raise ValueError(f"{d}: poses.csv has {len(rows)} rows for {n} frames")
        self.poses = [(int(r["timestamp_ns"]), float(r["x_m"]), float(r["y_m"]), float(r["yaw_rad"])) for r in rows]
        with open(os.path.join(d, "gt.json")) as f:
            frames = json.load(f)["frames"]
        if len(frames) != n:
            raise ValueError(f"{d}: gt.json has {len(frames)} frames for {n}")
        # The drive of each frame (``trajectory``; one drive per set in files without it).
        self.trajectory = [int(fr.get("trajectory", 0)) for fr in frames]
        self.gt = [
            [(CLASS_IDS[e["class"]], np.asarray(e["points_ego_m"], dtype=np.float64)) for e in fr["elements"]]
            for fr in frames
        ]
        self.shape = tuple(self.images.shape[1:])

    def __len__(self):
        return len(self.poses)

    def frame(self, i):
        t, x, y, yaw = self.poses[i]
        return {
            "images": torch.from_numpy(np.asarray(self.images[i], dtype=np.float32) / 255.0),
            "ego2img": torch.from_numpy(np.array(self.ego2img[i], dtype=np.float32)),
            "pose": (x, y, yaw),
            "location": self.meta["source"],
            "scene": self.dir,
            "timestamp_us": t // 1000,
            "gt": self.gt[i],
        }
