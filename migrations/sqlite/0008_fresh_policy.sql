-- The `fresh` policy (docs/DESIGN.md "Policies"): maps.policy may also be 'fresh'. SQLite
-- cannot alter a CHECK constraint, and rebuilding `maps` inside this transaction would cascade
-- onto the tables that reference it, so the constraint is widened in place, by SQLite's
-- documented procedure for changing a CHECK constraint that every row already satisfies: the
-- table's definition is edited in the schema and the schema version raised so every
-- connection reads it again.
PRAGMA writable_schema = ON;
UPDATE sqlite_schema
   SET sql = replace(sql, 'CHECK (policy IN (''paper'', ''hrmapnet''))',
                          'CHECK (policy IN (''paper'', ''hrmapnet'', ''fresh''))')
 WHERE type = 'table' AND name = 'maps';
PRAGMA writable_schema = OFF;
