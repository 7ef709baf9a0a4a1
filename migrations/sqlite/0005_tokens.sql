-- Access tokens (--auth tokens), as migrations/postgres/0004_tokens.sql: a token is
-- "hrmap_<id>_<secret>"; only a salted SHA-256 of the secret is stored.
CREATE TABLE tokens (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    role          TEXT    NOT NULL CHECK (role IN ('admin', 'vehicle', 'reader')),
    vehicle_id    TEXT,
    maps          TEXT,
    salt          BLOB    NOT NULL,
    secret_sha256 BLOB    NOT NULL,
    created_at_ns INTEGER NOT NULL,
    expires_at_ns INTEGER,
    revoked_at_ns INTEGER
);
