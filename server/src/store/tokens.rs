//! The `tokens` table: create (the secret is returned once, only its salted hash is stored),
//! list, revoke, and the lookup authentication does.

use sqlx::Row;

use super::{Store, Writer};
use crate::auth::{NewToken, Role, TokenRow, TOKEN_PREFIX};
use crate::error::{Result, ServerError};

fn token_row(row: &sqlx::any::AnyRow) -> Result<TokenRow> {
    let role: String = row.try_get(1)?;
    let maps: Option<String> = row.try_get(3)?;
    Ok(TokenRow {
        id: row.try_get(0)?,
        role: Role::parse(&role)
            .map_err(|_| ServerError::Corrupt(format!("token role '{role}'")))?,
        vehicle_id: row.try_get(2)?,
        maps: maps.map(|m| m.split(',').map(str::to_owned).collect()),
        salt: row.try_get(4)?,
        secret_sha256: row.try_get(5)?,
        created_at_ns: row.try_get(6)?,
        expires_at_ns: row.try_get(7)?,
        revoked_at_ns: row.try_get(8)?,
    })
}

const COLUMNS: &str = "id, role, vehicle_id, maps, salt, secret_sha256, created_at_ns, \
                       expires_at_ns, revoked_at_ns";

impl Store {
    /// Stores a new token; returns its row and the token itself (shown once: only a salted
    /// hash of its secret is kept).
    pub async fn create_token(&self, new: &NewToken) -> Result<(TokenRow, String)> {
        new.validate()?;
        let secret = crate::auth::tokens_hex(&crate::auth::tokens_random(32)?);
        let salt = crate::auth::tokens_random(16)?;
        let digest = crate::auth::tokens_hash(&salt, secret.as_bytes());
        let mut tx = self.write_tx(Writer::Requests).await?;
        let row = sqlx::query(&format!(
            "INSERT INTO tokens (role, vehicle_id, maps, salt, secret_sha256, created_at_ns, \
             expires_at_ns) VALUES ($1, $2, $3, $4, $5, $6, $7) RETURNING {COLUMNS}"
        ))
        .bind(new.role.as_str())
        .bind(new.vehicle_id.as_deref())
        .bind(new.maps.as_ref().map(|m| m.join(",")))
        .bind(&salt[..])
        .bind(&digest[..])
        .bind(crate::auth::now_ns())
        .bind(new.expires_at_ns)
        .fetch_one(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
        let row = token_row(&row)?;
        tx.commit().await?;
        let token = format!("{TOKEN_PREFIX}{}_{secret}", row.id);
        Ok((row, token))
    }

    /// Every token, by id (secrets are not stored, so none is shown).
    pub async fn list_tokens(&self) -> Result<Vec<TokenRow>> {
        let rows = sqlx::query(&format!("SELECT {COLUMNS} FROM tokens ORDER BY id"))
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(token_row).collect()
    }

    /// The token with this id.
    pub async fn token(&self, id: i64) -> Result<Option<TokenRow>> {
        let row = sqlx::query(&format!("SELECT {COLUMNS} FROM tokens WHERE id = $1"))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(token_row).transpose()
    }

    /// Revokes token `id`; false when there is no such token (revoking twice keeps the first
    /// time).
    pub async fn revoke_token(&self, id: i64) -> Result<bool> {
        let mut tx = self.write_tx(Writer::Requests).await?;
        let found = sqlx::query("SELECT id FROM tokens WHERE id = $1")
            .bind(id)
            .fetch_optional(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?
            .is_some();
        sqlx::query("UPDATE tokens SET revoked_at_ns = $2 WHERE id = $1 AND revoked_at_ns IS NULL")
            .bind(id)
            .bind(crate::auth::now_ns())
            .execute(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        tx.commit().await?;
        Ok(found)
    }
}
