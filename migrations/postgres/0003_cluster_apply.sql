-- What a cluster of nodes needs to divide the merging and to acknowledge across nodes.

-- The lease buckets an upload's tiles fall in, as a 64-bit mask (bit b = bucket b; see
-- docs/DESIGN.md, "Cluster"): a node tails only the rows of the buckets it holds. NULL (rows
-- written before this column) means "any bucket".
ALTER TABLE uploads ADD COLUMN buckets BIGINT;

-- ready: the holder has loaded the bucket's tiles and replayed the log into them under this
-- epoch. checkpoint_seq: every stored tile of the bucket includes all of the bucket's uploads
-- with seq <= checkpoint_seq (written in the transaction that stores the tiles).
ALTER TABLE cluster_leases ADD COLUMN ready BOOLEAN NOT NULL DEFAULT false;
ALTER TABLE cluster_leases ADD COLUMN checkpoint_seq BIGINT NOT NULL DEFAULT 0;

-- The node has applied every upload with seq <= applied_seq to the buckets it holds ready.
ALTER TABLE cluster_nodes ADD COLUMN applied_seq BIGINT NOT NULL DEFAULT 0;
