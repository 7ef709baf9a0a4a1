//! The registry of a cluster node follows the database: maps created on other nodes are added
//! when a request names them, when the log mentions them and when the maps are listed. A node
//! holds tiles only for the buckets it owns.

use std::collections::HashMap;
use std::sync::Arc;

use crate::error::{Result, ServerError};
use crate::state::{MapState, Registry};
use crate::store::Store;

/// Adds to `registry` the maps stored and not in it yet (quarantining rows that do not
/// decode).
pub async fn refresh(store: &Store, registry: &Registry) -> Result<()> {
    for row in store.list_maps().await? {
        match row {
            Ok(row) => {
                if !registry.contains(&row.name) {
                    let map = MapState::new(row.id, row.name, row.policy, HashMap::new(), 0, 0);
                    map.set_checkpoint_seq(row.checkpoint_seq);
                    // An imported map has stored tiles from its first moment (a created one
                    // has none yet): they are in the store, loaded when a merge needs them.
                    if row.checkpoint_seq > 0 {
                        map.set_cold(store.tile_keys(row.id).await?);
                    }
                    registry.insert(Arc::new(map));
                }
            }
            Err(bad) => {
                if !registry.contains(&bad.name) {
                    registry.quarantine(bad.name, bad.reason);
                }
            }
        }
    }
    Ok(())
}

/// The map `name`, looked up in the database when this node does not know it yet.
pub async fn get(store: &Store, registry: &Registry, name: &str) -> Result<Arc<MapState>> {
    match registry.get(name) {
        Err(ServerError::MapNotFound(_)) => {
            refresh(store, registry).await?;
            registry.get(name)
        }
        other => other,
    }
}
