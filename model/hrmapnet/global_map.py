"""The global map kept during training (HRMapNet, Sec. 3.5): set empty at the start of each
epoch and updated from the model's own predictions, so the priors the model learns from are
those a fleet would have built. The rules are DESIGN.md's (paper policy: initial 0, S+ = 30,
S- = 1, prior when v > 24; retrieval by nearest cell; update by inverse mapping of every
global pixel whose centre falls in the window), in numpy, tiled like the service (256 px)."""

import math

import numpy as np

RES = 0.3
TILE = 256


class GlobalMap:
    """One map frame (a nuScenes location)."""

    def __init__(self, initial=0, s_plus=30, s_minus=1, s_th=24, v_min=0, v_max=255):
        self.initial, self.s_plus, self.s_minus, self.s_th = initial, s_plus, s_minus, s_th
        self.v_min, self.v_max = v_min, v_max
        self.tiles = {}

    def reset(self):
        """Empty again (the start of an epoch)."""
        self.tiles = {}

    def _tile(self, tx, ty, create):
        key = (tx, ty)
        if key not in self.tiles:
            if not create:
                return None
            self.tiles[key] = np.full((3, TILE, TILE), self.initial, dtype=np.uint8)
        return self.tiles[key]

    def _read(self, i, j):
        """Values ``[3, n]`` at global pixels ``(i, j)`` (absent tiles read as initial)."""
        out = np.full((3, i.size), self.initial, dtype=np.uint8)
        tx, ty = np.floor_divide(i, TILE), np.floor_divide(j, TILE)
        for key in set(zip(tx.tolist(), ty.tolist())):
            tile = self._tile(key[0], key[1], False)
            if tile is None:
                continue
            sel = (tx == key[0]) & (ty == key[1])
            out[:, sel] = tile[:, j[sel] - key[1] * TILE, i[sel] - key[0] * TILE]
        return out

    def local_values(self, x, y, yaw):
        """Raw values ``[3, 200, 100]`` at the pose (paper eq. 1)."""
        r = np.arange(200)
        c = np.arange(100)
        xr = 30.0 - (r + 0.5) * RES
        yc = 15.0 - (c + 0.5) * RES
        px, py = np.meshgrid(xr, yc, indexing="ij")
        cs, sn = math.cos(yaw), math.sin(yaw)
        gx = cs * px - sn * py + x
        gy = sn * px + cs * py + y
        i = np.floor(gx / RES).astype(np.int64).ravel()
        j = np.floor(gy / RES).astype(np.int64).ravel()
        return self._read(i, j).reshape(3, 200, 100)

    def local_map(self, x, y, yaw):
        """The prior ``values > S_th`` as float32 0/1 ``[3, 200, 100]``."""
        return (self.local_values(x, y, yaw) > self.s_th).astype(np.float32)

    def update(self, x, y, yaw, raster):
        """Merges a binary local raster ``[3, 200, 100]`` observed at the pose."""
        cs, sn = math.cos(yaw), math.sin(yaw)
        corners = [(30, 15), (30, -15), (-30, 15), (-30, -15)]
        gxs = [cs * a - sn * b + x for a, b in corners]
        gys = [sn * a + cs * b + y for a, b in corners]
        i0, i1 = math.floor(min(gxs) / RES) - 1, math.floor(max(gxs) / RES) + 1
        j0, j1 = math.floor(min(gys) / RES) - 1, math.floor(max(gys) / RES) + 1
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        ii, jj = ii.ravel(), jj.ravel()
        gx, gy = (ii + 0.5) * RES - x, (jj + 0.5) * RES - y
        px = cs * gx + sn * gy
        py = -sn * gx + cs * gy
        r = np.floor((30.0 - px) / RES).astype(np.int64)
        c = np.floor((15.0 - py) / RES).astype(np.int64)
        inside = (r >= 0) & (r < 200) & (c >= 0) & (c < 100)
        ii, jj, r, c = ii[inside], jj[inside], r[inside], c[inside]
        observed = raster[:, r, c].astype(bool)
        tx, ty = np.floor_divide(ii, TILE), np.floor_divide(jj, TILE)
        for key in set(zip(tx.tolist(), ty.tolist())):
            sel = (tx == key[0]) & (ty == key[1])
            tile = self._tile(key[0], key[1], True)
            li, lj = ii[sel] - key[0] * TILE, jj[sel] - key[1] * TILE
            v = tile[:, lj, li].astype(np.int32)
            seen = observed[:, sel]
            v = np.where(seen, np.minimum(v + self.s_plus, self.v_max), np.maximum(v - self.s_minus, self.v_min))
            tile[:, lj, li] = v.astype(np.uint8)
