-- The SHA-256 of each upload's decoded bit-packed raster (7,500 bytes), kept when the upload
-- log is compacted: a repeated upload id is an idempotent duplicate only when its pose and this
-- hash match the stored upload; otherwise it is refused (ALREADY_EXISTS). NULL for rows stored
-- before this migration (their raster, when not compacted, is hashed on demand).
ALTER TABLE uploads ADD COLUMN raster_sha256 BLOB;

-- One row the server rewrites to find out whether the store can commit again after a failure.
CREATE TABLE store_probe (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    n  INTEGER NOT NULL
);
INSERT INTO store_probe (id, n) VALUES (1, 0);
