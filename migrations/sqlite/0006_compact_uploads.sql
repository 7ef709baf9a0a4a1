-- Compact uploads (docs/DESIGN.md "Compact uploads"): when compact = 1, raster holds a
-- zstd-compressed compact update instead of a bit-packed local raster.
ALTER TABLE uploads ADD COLUMN compact INTEGER NOT NULL DEFAULT 0;
