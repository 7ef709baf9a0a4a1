"""nuScenes v1.0 for training: key frames with their six camera images, exact calibration
(ego frame of DESIGN.md to pixels, camera ego motion compensated to the LIDAR_TOP key frame),
the ego pose in the location's map frame, and GT vectors in the local window as MapTR builds
them from the map expansion (version >= 1.3):

- dividers (class 0): ``road_divider`` and ``lane_divider`` lines;
- ped crossings (class 1): ``ped_crossing`` polygons (their outline, a closed polygon);
- boundaries (class 2): the outline (exterior and holes) of the union of ``road_segment`` and
  ``lane`` polygons;

each clipped to the 60 m x 30 m window (a line that leaves and re-enters gives two pieces).

Point it at a dataroot with ``v1.0-*/*.json``, ``samples/CAM_*/*.jpg`` and
``maps/expansion/<location>.json``."""

import json
import math
import os

import numpy as np
import torch

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
WINDOW_RADIUS_M = math.hypot(30.0, 15.0)


def quat_to_matrix(q):
    """Rotation matrix of a quaternion ``[w, x, y, z]``."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform(record):
    """4 x 4 ``parent_from_child`` of a record with ``translation`` and ``rotation``."""
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(record["rotation"])
    m[:3, 3] = record["translation"]
    return m


def yaw_of(rotation):
    r = quat_to_matrix(rotation)
    return math.atan2(r[1, 0], r[0, 0])


class ExpansionMap:
    """One location's map expansion, queried for the GT vectors of a window."""

    def __init__(self, path):
        from shapely.geometry import LineString, Polygon

        with open(path) as f:
            data = json.load(f)
        version = data.get("version", "0")
        if tuple(int(p) for p in version.split(".")[:2]) < (1, 3):
            raise ValueError(f"{path}: map expansion version {version}; 1.3 or later is needed")
        nodes = {n["token"]: (n["x"], n["y"]) for n in data["node"]}
        lines = {l["token"]: l["node_tokens"] for l in data["line"]}
        polys = {p["token"]: p for p in data["polygon"]}

        def line(token):
            return LineString([nodes[t] for t in lines[token]])

        def polygon(token):
            p = polys[token]
            holes = [[nodes[t] for t in h["node_tokens"]] for h in p.get("holes", [])]
            return Polygon([nodes[t] for t in p["exterior_node_tokens"]], holes)

        self.dividers = [line(r["line_token"]) for layer in ("road_divider", "lane_divider") for r in data.get(layer, [])]
        self.crossings = [polygon(r["polygon_token"]) for r in data.get("ped_crossing", [])]
        self.road = [polygon(r["polygon_token"]) for layer in ("road_segment", "lane") for r in data.get(layer, [])]

    def vectors(self, x, y, yaw):
        """GT ``[(class_id, points [N, 2] ego metres)]`` in the window at the pose."""
        from shapely import affinity
        from shapely.geometry import Point, box
        from shapely.ops import unary_union

        near = Point(x, y).buffer(WINDOW_RADIUS_M + 1.0)
        window = box(-30.0, -15.0, 30.0, 15.0)
        cs, sn = math.cos(yaw), math.sin(yaw)
        # ego = R^T (map - t): the affine matrix [a, b, d, e, xoff, yoff]
        to_ego = [cs, sn, -sn, cs, -(cs * x + sn * y), -(-sn * x + cs * y)]

        def ego(g):
            return affinity.affine_transform(g, to_ego)

        out = []
        for g in self.dividers:
            if g.intersects(near):
                out += [(0, p) for p in _line_pieces(ego(g).intersection(window))]
        for g in self.crossings:
            if g.intersects(near):
                clipped = ego(g).intersection(window)
                for poly in getattr(clipped, "geoms", [clipped]):
                    if poly.geom_type == "Polygon" and not poly.is_empty:
                        out.append((1, np.asarray(poly.exterior.coords)[:-1]))
        road = [g for g in self.road if g.intersects(near)]
        if road:
            union = ego(unary_union(road))
            for poly in getattr(union, "geoms", [union]):
                if poly.geom_type != "Polygon":
                    continue
                for ring in [poly.exterior, *poly.interiors]:
                    out += [(2, p) for p in _line_pieces(ring.intersection(window))]
        return out


def _line_pieces(g):
    if g.is_empty:
        return []
    if g.geom_type == "LineString":
        pts = np.asarray(g.coords)
        return [pts] if len(pts) >= 2 else []
    if g.geom_type in ("MultiLineString", "GeometryCollection"):
        return [p for part in g.geoms for p in _line_pieces(part)]
    return []


class NuScenesDataset(torch.utils.data.Dataset):
    """Key frames of the given scenes (all when ``scenes`` is None), in scene order."""

    def __init__(self, dataroot, version="v1.0-trainval", scenes=None, image_size=(480, 800)):
        self.root = dataroot
        self.image_size = image_size
        tables = os.path.join(dataroot, version)
        if not os.path.isdir(tables):
            raise FileNotFoundError(f"{tables}: no nuScenes tables (is the dataroot and version right?)")

        def load(name):
            with open(os.path.join(tables, f"{name}.json")) as f:
                return {r["token"]: r for r in json.load(f)}

        self.scene, self.sample, self.sample_data = load("scene"), load("sample"), load("sample_data")
        self.ego_pose, self.calib, self.sensor, self.log = load("ego_pose"), load("calibrated_sensor"), load("sensor"), load("log")
        channel = {t: self.sensor[c["sensor_token"]]["channel"] for t, c in self.calib.items()}
        self.key_data = {}
        for sd in self.sample_data.values():
            if sd.get("is_key_frame", False):
                self.key_data[(sd["sample_token"], channel[sd["calibrated_sensor_token"]])] = sd
        wanted = None if scenes is None else set(scenes)
        self.frames = []
        for sc in sorted(self.scene.values(), key=lambda s: s["name"]):
            if wanted is not None and sc["name"] not in wanted:
                continue
            token = sc["first_sample_token"]
            while token:
                self.frames.append((sc, token))
                token = self.sample[token]["next"]
        self.maps = {}

    def __len__(self):
        return len(self.frames)

    def location(self, scene):
        return self.log[scene["log_token"]]["location"]

    def frame_location(self, index):
        """The location of frame ``index``, without reading its images."""
        return self.location(self.frames[index][0])

    def drives(self):
        """The indices of each scene's key frames, in time order."""
        out = {}
        for i, (sc, _) in enumerate(self.frames):
            out.setdefault(sc["token"], []).append(i)
        return list(out.values())

    def map(self, location):
        if location not in self.maps:
            self.maps[location] = ExpansionMap(os.path.join(self.root, "maps", "expansion", f"{location}.json"))
        return self.maps[location]

    def __getitem__(self, index):
        from PIL import Image

        scene, token = self.frames[index]
        lidar = self.key_data[(token, "LIDAR_TOP")]
        ego_rec = self.ego_pose[lidar["ego_pose_token"]]
        global_from_ego = transform(ego_rec)
        h, w = self.image_size
        images, mats = [], []
        for cam in CAMERAS:
            sd = self.key_data[(token, cam)]
            calib = self.calib[sd["calibrated_sensor_token"]]
            ego_cam_from_global = np.linalg.inv(transform(self.ego_pose[sd["ego_pose_token"]]))
            cam_from_ego_cam = np.linalg.inv(transform(calib))
            img = Image.open(os.path.join(self.root, sd["filename"])).convert("RGB")
            sx, sy = w / img.width, h / img.height
            k = np.eye(4)
            k[:3, :3] = np.asarray(calib["camera_intrinsic"])
            k[0] *= sx
            k[1] *= sy
            mats.append(k @ cam_from_ego_cam @ ego_cam_from_global @ global_from_ego)
            img = img.resize((w, h), Image.BILINEAR)
            images.append(torch.from_numpy(np.asarray(img, dtype=np.float32) / 255.0).permute(2, 0, 1))
        x, y = ego_rec["translation"][0], ego_rec["translation"][1]
        yaw = yaw_of(ego_rec["rotation"])
        location = self.location(scene)
        return {
            "images": torch.stack(images),
            "ego2img": torch.tensor(np.stack(mats), dtype=torch.float32),
            "pose": (x, y, yaw),
            "location": location,
            "scene": scene["name"],
            "timestamp_us": self.sample[token]["timestamp"],
            "gt": self.map(location).vectors(x, y, yaw),
        }
