-- Where a map's frame lies on the Earth (docs/DESIGN.md "Georeference"), as
-- migrations/postgres/0006_map_anchors.sql: at most one anchor per map, its canonical spec.
CREATE TABLE map_anchors (
    map_id        INTEGER PRIMARY KEY REFERENCES maps(id) ON DELETE CASCADE,
    anchor        TEXT    NOT NULL,
    set_at_ns     INTEGER NOT NULL
);
