-- Cluster membership and partition leases (several server nodes on one PostgreSQL). Times are
-- the database's clock (now()), the one clock every node shares.

-- Nodes register and heartbeat here.
CREATE TABLE cluster_nodes (
    node_id      TEXT PRIMARY KEY,
    -- The gRPC address other nodes reach this node at (--advertise).
    advertise    TEXT NOT NULL,
    -- Its HTTP address, for GET /cluster.
    http         TEXT NOT NULL,
    started_at   TIMESTAMPTZ NOT NULL DEFAULT now(),
    heartbeat_at TIMESTAMPTZ NOT NULL DEFAULT now()
);

-- The tile grid's partitions are hashed into these buckets; each is merged by the node holding
-- its lease. epoch is the fencing token: it grows with every change of holder, and a write for
-- a bucket commits only while the writer's (node_id, epoch) holds an unexpired lease.
CREATE TABLE cluster_leases (
    bucket     BIGINT PRIMARY KEY,
    node_id    TEXT,
    epoch      BIGINT NOT NULL DEFAULT 0,
    expires_at TIMESTAMPTZ NOT NULL DEFAULT 'epoch'
);
INSERT INTO cluster_leases (bucket) SELECT generate_series(0, 63);
