-- Compact uploads (docs/DESIGN.md "Compact uploads"): when compact, raster holds a
-- zstd-compressed compact update instead of a bit-packed local raster.
ALTER TABLE uploads ADD COLUMN compact BOOLEAN NOT NULL DEFAULT FALSE;
