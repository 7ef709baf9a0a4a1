//! Partition leases on a real PostgreSQL (a fresh database): two nodes share the buckets
//! evenly, a node that stops renewing loses its buckets to the other once they expire, under a
//! new epoch, and its old lease no longer passes the fence; a transaction holding the fence
//! keeps its bucket from being taken until it ends, or until the database ends it for sitting
//! idle.

mod common;

use std::time::Duration;

use common::TestDb;
use hrmap_server::store::{fair_share, Store, Writer, LEASE_BUCKETS};

async fn fence_holds(store: &Store, node: &str, lease: hrmap_server::store::Lease) -> bool {
    let mut tx = store.write_tx(Writer::Cluster).await.unwrap();
    let held = store.fence(&mut tx, node, lease).await.unwrap();
    tx.commit().await.unwrap();
    held
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
async fn leases_are_shared_taken_over_after_expiry_and_fenced() {
    let db = TestDb::postgres("leases");
    let a = Store::open(db.url(), None).await.unwrap();
    let b = Store::open(db.url(), None).await.unwrap();
    let lease = Duration::from_millis(800);

    a.heartbeat("a", "10.0.0.1:50051", "10.0.0.1:8080")
        .await
        .unwrap();
    let live = a.live_nodes(Duration::from_secs(3)).await.unwrap();
    assert_eq!(live.len(), 1);
    assert_eq!(live[0].node_id, "a");
    assert!(live[0].heartbeat_age_s < 1.0, "{live:?}");
    let held_a = a.lease_round("a", lease, fair_share(1)).await.unwrap();
    assert_eq!(held_a.len(), LEASE_BUCKETS);
    assert!(held_a.iter().all(|l| l.epoch == 1), "{held_a:?}");

    // A second node: each keeps an even share; the buckets a frees get a new epoch under b.
    b.heartbeat("b", "10.0.0.2:50051", "10.0.0.2:8080")
        .await
        .unwrap();
    let live = b.live_nodes(Duration::from_secs(3)).await.unwrap();
    let ids: Vec<&str> = live.iter().map(|n| n.node_id.as_str()).collect();
    assert_eq!(ids, ["a", "b"]);
    let share = fair_share(live.len());
    let held_a = a.lease_round("a", lease, share).await.unwrap();
    let held_b = b.lease_round("b", lease, share).await.unwrap();
    assert_eq!((held_a.len(), held_b.len()), (32, 32));
    assert!(held_b.iter().all(|l| l.epoch == 2), "{held_b:?}");
    assert!(held_a
        .iter()
        .all(|l| !held_b.iter().any(|m| m.bucket == l.bucket)));
    let old = held_a[0];
    assert!(fence_holds(&a, "a", old).await);
    assert!(!fence_holds(&b, "b", old).await, "b never held a's bucket");

    // a stops renewing: once its leases expire, b takes them under a new epoch, and a's old
    // lease is fenced off.
    tokio::time::sleep(lease + Duration::from_millis(300)).await;
    let held_b = b.lease_round("b", lease, LEASE_BUCKETS).await.unwrap();
    assert_eq!(held_b.len(), LEASE_BUCKETS);
    let taken = held_b.iter().find(|l| l.bucket == old.bucket).unwrap();
    assert_eq!(taken.epoch, old.epoch + 1);
    assert!(
        !fence_holds(&a, "a", old).await,
        "an expired lease passed the fence"
    );
    assert!(fence_holds(&b, "b", *taken).await);
    assert!(a.lease_round("a", lease, share).await.unwrap().is_empty());

    // A transaction that passed the fence keeps the bucket until it ends, even past expiry.
    let short = Duration::from_millis(300);
    let held_b = b.lease_round("b", short, LEASE_BUCKETS).await.unwrap();
    let first = held_b[0];
    let mut tx = b.write_tx(Writer::Cluster).await.unwrap();
    assert!(b.fence(&mut tx, "b", first).await.unwrap());
    tokio::time::sleep(short + Duration::from_millis(300)).await;
    let held_a = a.lease_round("a", lease, LEASE_BUCKETS).await.unwrap();
    assert!(
        !held_a.iter().any(|l| l.bucket == first.bucket),
        "a bucket was taken while its holder's transaction held the fence"
    );
    assert!(
        !held_a.is_empty(),
        "the other expired buckets are free to take"
    );
    tx.commit().await.unwrap();
    let held_a = a.lease_round("a", lease, LEASE_BUCKETS).await.unwrap();
    assert!(held_a.iter().any(|l| l.bucket == first.bucket));
    a.close().await;
    b.close().await;
}

/// A node paused inside a transaction that passed the fence (SIGSTOP between its
/// statements) does not hold its bucket for ever: the database ends the idle transaction
/// after `NODE_IDLE_IN_TRANSACTION_TIMEOUT`, another node takes the bucket, and the paused
/// node's commit fails.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
async fn a_transaction_left_idle_releases_the_fence() {
    use hrmap_server::store::NODE_IDLE_IN_TRANSACTION_TIMEOUT;
    let db = TestDb::postgres("idle_fence");
    let a = Store::open_as(db.url(), None, Some("a")).await.unwrap();
    let b = Store::open_as(db.url(), None, Some("b")).await.unwrap();
    let short = Duration::from_millis(300);
    a.heartbeat("a", "x:1", "x:2").await.unwrap();
    let held = a.lease_round("a", short, LEASE_BUCKETS).await.unwrap();
    let first = held[0];
    let mut tx = a.write_tx(Writer::Cluster).await.unwrap();
    assert!(a.fence(&mut tx, "a", first).await.unwrap());
    // Past the lease but not the idle timeout: the fence still holds the bucket.
    tokio::time::sleep(short + Duration::from_millis(300)).await;
    let taken = b.lease_round("b", short, LEASE_BUCKETS).await.unwrap();
    assert!(!taken.iter().any(|l| l.bucket == first.bucket));
    assert!(!taken.is_empty());
    // Past the idle timeout: the database ended a's transaction; b takes the bucket.
    tokio::time::sleep(NODE_IDLE_IN_TRANSACTION_TIMEOUT + Duration::from_secs(1)).await;
    let taken = b.lease_round("b", short, LEASE_BUCKETS).await.unwrap();
    assert!(
        taken.iter().any(|l| l.bucket == first.bucket),
        "the idle transaction still holds the bucket"
    );
    assert!(
        tx.commit().await.is_err(),
        "the ended transaction committed"
    );
    a.close().await;
    b.close().await;
}

/// SQLite has no cluster: the lease calls say so.
#[tokio::test]
async fn sqlite_refuses_the_cluster_calls() {
    let db = TestDb::sqlite("leases");
    let store = Store::open(db.url(), None).await.unwrap();
    let e = store
        .heartbeat("a", "x:1", "x:2")
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("needs PostgreSQL"), "{e}");
    store.close().await;
}

/// A checkpoint of a bucket writes its tiles and watermark only while the lease is held: once
/// another node took the bucket, the old holder's checkpoint writes nothing of it (and says
/// which buckets it was fenced off), and it can no longer mark the bucket ready; a lease that
/// lapses while the tiles are written rolls the whole checkpoint back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[cfg_attr(
    not(hrmap_postgres_tests),
    ignore = "HRMAP_TEST_POSTGRES_URL was not set when the tests were built"
)]
async fn a_checkpoint_writes_only_the_buckets_still_held() {
    use hrmap_core::{Policy, Tile, TileKey};
    let db = TestDb::postgres("fenced_ckpt");
    let a = Store::open_as(db.url(), None, Some("a")).await.unwrap();
    let b = Store::open_as(db.url(), None, Some("b")).await.unwrap();
    let map = a.create_map("m", &Policy::paper()).await.unwrap();
    let lease = Duration::from_millis(600);
    let rows = tokio::sync::Mutex::new(());
    a.heartbeat("a", "x:1", "x:2").await.unwrap();
    let held = a.lease_round("a", lease, LEASE_BUCKETS).await.unwrap();
    assert!(a.mark_ready("a", held[0]).await.unwrap());
    let key = (0..)
        .map(|tx| TileKey::new(tx, 0))
        .find(|k| hrmap_server::cluster::partition::bucket_of(map.id, *k) == held[0].bucket)
        .unwrap();
    let tile = |v: u8| hrmap_proto::Bytes::from(Tile::filled(v).encode_zstd(1));
    let tiles =
        std::collections::HashMap::from([(held[0].bucket, vec![(map.id, key, 5, tile(1))])]);
    let fenced = a
        .checkpoint_buckets("a", &held[..1], &tiles, 7, &rows)
        .await
        .unwrap();
    assert!(fenced.is_empty());
    assert_eq!(a.bucket_checkpoint(held[0].bucket).await.unwrap(), 7);

    // a stops renewing; b takes every bucket under a new epoch.
    tokio::time::sleep(lease + Duration::from_millis(300)).await;
    b.heartbeat("b", "y:1", "y:2").await.unwrap();
    let taken = b.lease_round("b", lease, LEASE_BUCKETS).await.unwrap();
    assert_eq!(taken.len(), LEASE_BUCKETS);
    let stale =
        std::collections::HashMap::from([(held[0].bucket, vec![(map.id, key, 9, tile(2))])]);
    let fenced = a
        .checkpoint_buckets("a", &held[..1], &stale, 11, &rows)
        .await
        .unwrap();
    assert_eq!(fenced, vec![held[0].bucket]);
    let stored = a.load_tiles_at(map.id, &[key]).await.unwrap();
    assert_eq!(stored.len(), 1);
    assert_eq!(stored[0].1, 5, "the fenced checkpoint wrote its tile");
    assert_eq!(a.bucket_checkpoint(held[0].bucket).await.unwrap(), 7);
    assert!(!a.mark_ready("a", held[0]).await.unwrap());

    // A bucket taken over while its holder's checkpoint writes the tiles (the lease rows'
    // lock held meanwhile, as a lease round holds it): the checkpoint is rolled back whole.
    let lease_b = taken
        .iter()
        .copied()
        .find(|l| l.bucket == held[0].bucket)
        .expect("b holds the bucket");
    let rows = std::sync::Arc::new(tokio::sync::Mutex::new(()));
    let guard = rows.clone().lock_owned().await;
    let late =
        std::collections::HashMap::from([(lease_b.bucket, vec![(map.id, key, 13, tile(3))])]);
    let checkpoint = {
        let (b, rows) = (b.clone(), rows.clone());
        tokio::spawn(async move {
            b.checkpoint_buckets("b", &[lease_b], &late, 20, &rows)
                .await
        })
    };
    tokio::time::sleep(lease + Duration::from_millis(300)).await;
    a.heartbeat("a", "x:1", "x:2").await.unwrap();
    let retaken = a.lease_round("a", lease, LEASE_BUCKETS).await.unwrap();
    assert!(retaken.iter().any(|l| l.bucket == lease_b.bucket));
    drop(guard);
    let e = checkpoint.await.unwrap().unwrap_err().to_string();
    assert!(e.contains("was lost during the checkpoint"), "{e}");
    let stored = b.load_tiles_at(map.id, &[key]).await.unwrap();
    assert_eq!(stored.len(), 1);
    assert_eq!(stored[0].1, 5, "the rolled-back checkpoint wrote its tile");
    assert_eq!(b.bucket_checkpoint(lease_b.bucket).await.unwrap(), 7);
    a.close().await;
    b.close().await;
}
