-- HRMap schema v1: maps with their policy, the upload log (the write-ahead log of merges,
-- in commit order), and checkpointed tiles.

CREATE TABLE maps (
    id             INTEGER PRIMARY KEY,
    name           TEXT    NOT NULL UNIQUE,
    policy         TEXT    NOT NULL CHECK (policy IN ('paper', 'hrmapnet')),
    initial        INTEGER NOT NULL,
    s_plus         INTEGER NOT NULL,
    s_minus        INTEGER NOT NULL,
    s_th           INTEGER NOT NULL,
    v_min          INTEGER NOT NULL,
    v_max          INTEGER NOT NULL,
    -- Every stored tile of this map includes all uploads with seq <= checkpoint_seq.
    checkpoint_seq INTEGER NOT NULL DEFAULT 0,
    created_at_ns  INTEGER NOT NULL
);

-- One row per acknowledged upload; seq is the commit order, the order of the merge.
CREATE TABLE uploads (
    seq          INTEGER PRIMARY KEY AUTOINCREMENT,
    map_id       INTEGER NOT NULL REFERENCES maps (id),
    upload_id    TEXT    NOT NULL,
    vehicle_id   TEXT    NOT NULL,
    timestamp_ns INTEGER NOT NULL,
    x_m          REAL    NOT NULL,
    y_m          REAL    NOT NULL,
    yaw_rad      REAL    NOT NULL,
    -- The bit-packed raster as received (zstd-compressed when raster_zstd = 1).
    raster       BLOB    NOT NULL,
    raster_zstd  INTEGER NOT NULL,
    UNIQUE (map_id, upload_id)
);

-- Tiles: 3 x 256 x 256 u8 planes, zstd-compressed; version = seq of the last upload merged.
CREATE TABLE tiles (
    map_id  INTEGER NOT NULL REFERENCES maps (id),
    tx      INTEGER NOT NULL,
    ty      INTEGER NOT NULL,
    version INTEGER NOT NULL,
    data    BLOB    NOT NULL,
    PRIMARY KEY (map_id, tx, ty)
);
