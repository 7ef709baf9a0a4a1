-- Where a map's frame lies on the Earth (docs/DESIGN.md "Georeference"), as
-- migrations/sqlite/0007_map_anchors.sql: at most one anchor per map, its canonical spec.
CREATE TABLE map_anchors (
    map_id        BIGINT  PRIMARY KEY REFERENCES maps(id) ON DELETE CASCADE,
    anchor        TEXT    NOT NULL,
    set_at_ns     BIGINT  NOT NULL
);
