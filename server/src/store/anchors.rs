//! The `map_anchors` table: where each map's frame lies on the Earth (docs/DESIGN.md
//! "Georeference"), at most one canonical anchor spec per map.

use sqlx::Row;

use super::{Store, Writer};
use crate::error::{Result, ServerError};

impl Store {
    /// Map `map_id`'s anchor spec, if it has one.
    pub async fn map_anchor(&self, map_id: i64) -> Result<Option<String>> {
        let row = sqlx::query("SELECT anchor FROM map_anchors WHERE map_id = $1")
            .bind(map_id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|r| r.get(0)))
    }

    /// Sets map `map_id`'s anchor to `anchor` (a canonical spec). A map that has one keeps it
    /// ([`ServerError::AnchorExists`]) unless `force`; returns the anchor replaced.
    pub async fn set_map_anchor(
        &self,
        map: &str,
        map_id: i64,
        anchor: &str,
        force: bool,
    ) -> Result<Option<String>> {
        let mut tx = self.write_tx(Writer::Requests).await?;
        let old: Option<String> = sqlx::query("SELECT anchor FROM map_anchors WHERE map_id = $1")
            .bind(map_id)
            .fetch_optional(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?
            .map(|r| r.get(0));
        if let (Some(old), false) = (&old, force) {
            return Err(ServerError::AnchorExists {
                map: map.to_owned(),
                anchor: old.clone(),
            });
        }
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        sqlx::query(
            "INSERT INTO map_anchors (map_id, anchor, set_at_ns) VALUES ($1, $2, $3) \
             ON CONFLICT (map_id) DO UPDATE SET anchor = excluded.anchor, \
             set_at_ns = excluded.set_at_ns",
        )
        .bind(map_id)
        .bind(anchor)
        .bind(now_ns)
        .execute(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
        tx.commit().await?;
        Ok(old)
    }
}
