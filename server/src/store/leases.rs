//! Cluster membership and partition leases in PostgreSQL (`migrations/postgres/0002`): nodes
//! heartbeat into `cluster_nodes`; the [`LEASE_BUCKETS`] buckets the tile grid's partitions
//! hash into are held through `cluster_leases` rows with an expiry on the database's clock and
//! an epoch (the fencing token) that grows with every change of holder. [`Store::fence`] inside
//! a write transaction lets it commit only while the writer still holds the lease it names.
//! The cluster's tasks (`crate::cluster`) run on them.

use std::time::Duration;

use sqlx::Row;

use super::{Backend, Store, WriteTx};
use crate::error::{Result, ServerError};

/// Buckets the partitions hash into; each is merged by one node at a time.
pub const LEASE_BUCKETS: usize = 64;

/// A node as registered.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeRow {
    /// `--node-id`.
    pub node_id: String,
    /// `--advertise`: its gRPC address for the other nodes.
    pub advertise: String,
    /// Its HTTP address.
    pub http: String,
    /// Seconds since its last heartbeat (database clock).
    pub heartbeat_age_s: f64,
}

/// A lease held: the bucket and the epoch it was granted in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Lease {
    /// Bucket, `0..LEASE_BUCKETS`.
    pub bucket: u32,
    /// Fencing token of this holding.
    pub epoch: u64,
}

/// The buckets one of `live` nodes should hold: an even share, rounded up.
pub fn fair_share(live: usize) -> usize {
    LEASE_BUCKETS.div_ceil(live.max(1))
}

fn lease_of(row: &sqlx::any::AnyRow) -> Result<Lease> {
    let bucket: i64 = row.try_get(0)?;
    let epoch: i64 = row.try_get(1)?;
    Ok(Lease {
        bucket: u32::try_from(bucket)
            .map_err(|_| ServerError::Corrupt(format!("lease bucket {bucket}")))?,
        epoch: u64::try_from(epoch)
            .map_err(|_| ServerError::Corrupt(format!("lease epoch {epoch}")))?,
    })
}

impl Store {
    fn require_postgres(&self) -> Result<()> {
        if self.backend() != Backend::Postgres {
            return Err(ServerError::InvalidArgument(
                "a cluster of nodes needs PostgreSQL (--db postgres://...)".into(),
            ));
        }
        Ok(())
    }

    /// Registers `node_id` or refreshes its heartbeat (and addresses).
    pub async fn heartbeat(&self, node_id: &str, advertise: &str, http: &str) -> Result<()> {
        self.require_postgres()?;
        sqlx::query(
            "INSERT INTO cluster_nodes (node_id, advertise, http) VALUES ($1, $2, $3) \
             ON CONFLICT (node_id) DO UPDATE SET advertise = excluded.advertise, \
             http = excluded.http, heartbeat_at = now()",
        )
        .bind(node_id)
        .bind(advertise)
        .bind(http)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// The nodes whose last heartbeat is younger than `ttl`, by id.
    pub async fn live_nodes(&self, ttl: Duration) -> Result<Vec<NodeRow>> {
        self.require_postgres()?;
        let rows = sqlx::query(
            "SELECT node_id, advertise, http, \
             EXTRACT(EPOCH FROM now() - heartbeat_at)::DOUBLE PRECISION FROM cluster_nodes \
             WHERE heartbeat_at > now() - make_interval(secs => $1) ORDER BY node_id",
        )
        .bind(ttl.as_secs_f64())
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(NodeRow {
                    node_id: r.try_get(0)?,
                    advertise: r.try_get(1)?,
                    http: r.try_get(2)?,
                    heartbeat_age_s: r.try_get(3)?,
                })
            })
            .collect()
    }

    /// Every registered node with its published applied sequence number, by id.
    pub async fn all_nodes(&self) -> Result<Vec<(NodeRow, u64)>> {
        self.require_postgres()?;
        let rows = sqlx::query(
            "SELECT node_id, advertise, http, \
             EXTRACT(EPOCH FROM now() - heartbeat_at)::DOUBLE PRECISION, applied_seq \
             FROM cluster_nodes ORDER BY node_id",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok((
                    NodeRow {
                        node_id: r.try_get(0)?,
                        advertise: r.try_get(1)?,
                        http: r.try_get(2)?,
                        heartbeat_age_s: r.try_get(3)?,
                    },
                    r.try_get::<i64, _>(4)?.max(0) as u64,
                ))
            })
            .collect()
    }

    /// One lease round of `node_id`, in one transaction: renews its unexpired leases for
    /// `lease`, claims expired or free buckets (a new epoch each) while it holds fewer than
    /// `want`, and frees the highest of its buckets beyond `want`. Returns what it holds now,
    /// by bucket. A lease that expired before its renewal is not renewed: it may be claimed
    /// again, under a new epoch.
    pub async fn lease_round(
        &self,
        node_id: &str,
        lease: Duration,
        want: usize,
    ) -> Result<Vec<Lease>> {
        self.require_postgres()?;
        let mut tx = self.write_tx(super::Writer::Cluster).await?;
        let renewed = sqlx::query(
            "UPDATE cluster_leases SET expires_at = now() + make_interval(secs => $2) \
             WHERE node_id = $1 AND expires_at > now() RETURNING bucket, epoch",
        )
        .bind(node_id)
        .bind(lease.as_secs_f64())
        .fetch_all(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
        let mut held: Vec<Lease> = renewed.iter().map(lease_of).collect::<Result<_>>()?;
        if held.len() < want {
            let claimed = sqlx::query(
                "UPDATE cluster_leases SET node_id = $1, epoch = epoch + 1, ready = false, \
                 expires_at = now() + make_interval(secs => $2) \
                 WHERE bucket IN (SELECT bucket FROM cluster_leases \
                 WHERE node_id IS NULL OR expires_at <= now() ORDER BY bucket LIMIT $3 \
                 FOR UPDATE SKIP LOCKED) RETURNING bucket, epoch",
            )
            .bind(node_id)
            .bind(lease.as_secs_f64())
            .bind((want - held.len()) as i64)
            .fetch_all(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
            held.extend(claimed.iter().map(lease_of).collect::<Result<Vec<_>>>()?);
        }
        held.sort_unstable();
        while held.len() > want {
            let extra = held.pop().expect("more than want >= 0");
            sqlx::query(
                "UPDATE cluster_leases SET node_id = NULL, ready = false, expires_at = now() \
                 WHERE bucket = $1 AND node_id = $2 AND epoch = $3",
            )
            .bind(i64::from(extra.bucket))
            .bind(node_id)
            .bind(extra.epoch as i64)
            .execute(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        }
        tx.commit().await?;
        Ok(held)
    }

    /// Inside a write transaction: whether `node_id` still holds `lease` (same epoch, not
    /// expired). The lease row is locked `FOR SHARE` until the transaction ends, so no other
    /// node can take the bucket before this transaction commits; a writer that gets `false`
    /// must roll back (it was fenced off).
    pub async fn fence(&self, tx: &mut WriteTx<'_>, node_id: &str, lease: Lease) -> Result<bool> {
        self.lease_check(tx, node_id, lease, " FOR SHARE").await
    }

    /// [`Store::fence`] without the lock: whether `node_id` holds `lease` as of now (a first
    /// check; only a fence makes it hold until the commit).
    pub async fn holds(&self, tx: &mut WriteTx<'_>, node_id: &str, lease: Lease) -> Result<bool> {
        self.lease_check(tx, node_id, lease, "").await
    }

    async fn lease_check(
        &self,
        tx: &mut WriteTx<'_>,
        node_id: &str,
        lease: Lease,
        lock: &str,
    ) -> Result<bool> {
        self.require_postgres()?;
        let row = sqlx::query(&format!(
            "SELECT 1 FROM cluster_leases WHERE bucket = $1 AND node_id = $2 AND epoch = $3 \
             AND expires_at > now(){lock}"
        ))
        .bind(i64::from(lease.bucket))
        .bind(node_id)
        .bind(lease.epoch as i64)
        .fetch_optional(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
        Ok(row.is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_cover_every_bucket() {
        assert_eq!(fair_share(0), 64);
        assert_eq!(fair_share(1), 64);
        assert_eq!(fair_share(3), 22);
        assert!(fair_share(3) * 3 >= LEASE_BUCKETS);
        assert_eq!(fair_share(100), 1);
    }
}
