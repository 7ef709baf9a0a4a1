//! The calls that change which maps exist (an admin token's, on servers with `--auth
//! tokens`), apart from a vehicle's reads and uploads: [`MapConnection::admin`].

use hrmap_core::{Policy, PolicyKind};
use hrmap_proto::v1;

use super::MapConnection;
use crate::error::Result;
use hrmap_proto::{CreateMap, ImportChunk, MapInfo};

/// Map administration over a connection ([`MapConnection::admin`]).
pub struct Admin<'a> {
    conn: &'a mut MapConnection,
}

impl MapConnection {
    /// The administration calls: creating and importing maps.
    pub fn admin(&mut self) -> Admin<'_> {
        Admin { conn: self }
    }
}

impl Admin<'_> {
    /// Creates a map with `policy` ([`Policy::default`] is the recommended one).
    pub async fn create_map(&mut self, name: &str, policy: &Policy) -> Result<MapInfo> {
        let req = CreateMap {
            name: name.to_owned(),
            policy: *policy,
        };
        let req = self.conn.request(v1::CreateMapRequest::from(req));
        let reply = self.conn.inner.create_map(req).await?;
        Ok(reply.into_inner().try_into()?)
    }

    /// Creates a map with a rule's default parameters.
    pub async fn create_map_default(&mut self, name: &str, kind: PolicyKind) -> Result<MapInfo> {
        self.create_map(name, &Policy::default_for(kind)).await
    }

    /// Creates a map from `chunks` (the first names the map and its policy), all or nothing.
    pub async fn import_map(&mut self, chunks: Vec<ImportChunk>) -> Result<MapInfo> {
        let messages: Vec<v1::ImportMapChunk> = chunks.into_iter().map(Into::into).collect();
        let stream = tonic::codegen::tokio_stream::iter(messages);
        let req = self.conn.request(stream);
        let reply = self.conn.inner.import_map(req).await?;
        Ok(reply.into_inner().try_into()?)
    }
}
