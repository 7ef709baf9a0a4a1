"""HRMap's map file, format version 1 (docs/DESIGN.md, "Map files"; the Rust reader and writer
are cli/src/formats/map_file.rs): what `hrmap map export` writes and `hrmap map import` reads.

    magic "HRMAPMAP" | version u32 LE = 1 | header length u32 LE | header JSON |
    per tile: tx i32 LE, ty i32 LE, version u64 LE, length u32 LE, zstd of the tile's
    3 x 256 x 256 uint8 planes (channel-major, row = j, column = i) | SHA-256 of all before
"""

import hashlib
import json
import struct

import numpy as np
import zstandard

MAGIC = b"HRMAPMAP"
FORMAT_VERSION = 1
TILE = 256
RES = 0.3
CHANNELS = ["divider", "ped_crossing", "boundary"]
# The hrmapnet policy's parameters (DESIGN.md, policies).
HRMAPNET_POLICY = {"kind": "hrmapnet", "initial": 100, "s_plus": 30, "s_minus": 1, "s_th": 124,
                   "v_min": 2, "v_max": 240}


def encode(name, policy, tiles, source):
    """The file's bytes. `tiles`: {(tx, ty): (version, uint8 array [3, 256, 256])}."""
    keys = sorted(tiles)
    header = {"format": "hrmap-map", "name": name, "policy": policy, "res_m": RES,
              "tile_px": TILE, "channels": CHANNELS, "tiles": len(keys), "source": source}
    head = json.dumps(header, separators=(",", ":")).encode()
    out = bytearray(MAGIC + struct.pack("<II", FORMAT_VERSION, len(head)) + head)
    compressor = zstandard.ZstdCompressor(level=3)
    for key in keys:
        version, planes = tiles[key]
        planes = np.ascontiguousarray(planes, dtype=np.uint8)
        assert planes.shape == (3, TILE, TILE), planes.shape
        data = compressor.compress(planes.tobytes())
        out += struct.pack("<iiQI", key[0], key[1], version, len(data)) + data
    out += hashlib.sha256(out).digest()
    return bytes(out)


def decode(data):
    """(header, {(tx, ty): (version, planes [3, 256, 256])}) of a file's bytes; raises
    ValueError on anything the format does not allow."""
    if data[:8] != MAGIC:
        raise ValueError("not an HRMap map file")
    if hashlib.sha256(data[:-32]).digest() != data[-32:]:
        raise ValueError("checksum mismatch")
    version, hlen = struct.unpack_from("<II", data, 8)
    if version != FORMAT_VERSION:
        raise ValueError(f"format version {version}")
    header = json.loads(data[16:16 + hlen])
    at = 16 + hlen
    tiles = {}
    decompressor = zstandard.ZstdDecompressor()
    for _ in range(header["tiles"]):
        tx, ty, v, n = struct.unpack_from("<iiQI", data, at)
        at += 20
        raw = decompressor.decompress(data[at:at + n], max_output_size=3 * TILE * TILE)
        if len(raw) != 3 * TILE * TILE:
            raise ValueError(f"tile ({tx}, {ty}) is {len(raw)} bytes")
        tiles[(tx, ty)] = (v, np.frombuffer(raw, np.uint8).reshape(3, TILE, TILE))
        at += n
    if at != len(data) - 32:
        raise ValueError("bytes after the last tile")
    return header, tiles
