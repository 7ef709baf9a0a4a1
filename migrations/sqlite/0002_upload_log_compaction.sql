-- Upload-log compaction (opt-in, `--compact-upload-log`): rasters of uploads at or below a
-- map's checkpoint are no longer needed to rebuild it; their rows (ids, poses, times) stay, so
-- idempotency and history are kept. compacted_seq: rasters up to it have been emptied.
ALTER TABLE maps ADD COLUMN compacted_seq INTEGER NOT NULL DEFAULT 0;
