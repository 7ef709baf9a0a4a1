-- The lease buckets an upload's tiles fall in (a 64-bit mask; the cluster of nodes on
-- PostgreSQL reads it, a single SQLite node only writes it, so that the log has the same
-- columns on both backends). NULL for rows written before it.
ALTER TABLE uploads ADD COLUMN buckets INTEGER;
