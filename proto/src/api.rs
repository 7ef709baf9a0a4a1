//! The API's messages as domain values, and their conversions to and from the wire. The
//! server and the client speak these and convert with this module's `From`/`TryFrom` impls
//! (the policy, pose, tile key and timestamp conversions are in `convert`).
//!
//! Conversions from the wire validate what the domain requires (a pose is finite and in
//! range, a timestamp is from 1970 to 2100, a policy is consistent, every tile has its key)
//! and name the field that failed. Byte payloads are `Bytes`: a tile held by the server is
//! sent without being copied.

use hrmap_core::{Policy, Pose2, TileKey};
use prost::bytes::Bytes;

use crate::convert::{policy_from_wire, policy_to_wire, pose_from_wire, timestamp_from_wire};
use crate::v1::{self, get_tiles_request::Selector};
use crate::ConvertError;

/// A map as the server describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct MapInfo {
    /// Name.
    pub name: String,
    /// Policy and parameters.
    pub policy: Policy,
    /// Uploads applied.
    pub uploads: u64,
    /// Tiles stored.
    pub tiles: u64,
    /// Sequence number of the last upload applied.
    pub last_seq: u64,
    /// Why the server quarantined the map (its stored rows did not decode); it serves nothing.
    pub quarantined: Option<String>,
}

impl MapInfo {
    /// A quarantined map: its name and why (its policy and counts are not known).
    pub fn quarantined(name: String, reason: String) -> Self {
        Self {
            name,
            policy: Policy::paper(),
            uploads: 0,
            tiles: 0,
            last_seq: 0,
            quarantined: Some(reason),
        }
    }
}

impl From<MapInfo> for v1::Map {
    fn from(m: MapInfo) -> Self {
        match m.quarantined {
            // A quarantined map is sent without a policy: the server could not read it.
            Some(reason) => Self {
                name: m.name,
                quarantined: reason,
                ..Self::default()
            },
            None => Self {
                name: m.name,
                policy: Some(policy_to_wire(&m.policy)),
                uploads: m.uploads,
                tiles: m.tiles,
                last_seq: m.last_seq,
                quarantined: String::new(),
            },
        }
    }
}

impl TryFrom<v1::Map> for MapInfo {
    type Error = ConvertError;
    fn try_from(m: v1::Map) -> Result<Self, ConvertError> {
        if !m.quarantined.is_empty() {
            return Ok(Self::quarantined(m.name, m.quarantined));
        }
        let policy = policy_from_wire(m.policy.as_ref())?;
        Ok(Self {
            name: m.name,
            policy,
            uploads: m.uploads,
            tiles: m.tiles,
            last_seq: m.last_seq,
            quarantined: None,
        })
    }
}

impl From<&str> for v1::GetMapRequest {
    fn from(name: &str) -> Self {
        Self {
            name: name.to_owned(),
        }
    }
}

impl FromIterator<MapInfo> for v1::ListMapsResponse {
    fn from_iter<I: IntoIterator<Item = MapInfo>>(maps: I) -> Self {
        Self {
            maps: maps.into_iter().map(Into::into).collect(),
        }
    }
}

impl TryFrom<v1::ListMapsResponse> for Vec<MapInfo> {
    type Error = ConvertError;
    fn try_from(r: v1::ListMapsResponse) -> Result<Self, ConvertError> {
        r.maps.into_iter().map(MapInfo::try_from).collect()
    }
}

/// A request to create a map.
#[derive(Debug, Clone, PartialEq)]
pub struct CreateMap {
    /// The new map's name.
    pub name: String,
    /// Its policy (checked by the server for a new map).
    pub policy: Policy,
}

impl From<CreateMap> for v1::CreateMapRequest {
    fn from(c: CreateMap) -> Self {
        Self {
            name: c.name,
            policy: Some(policy_to_wire(&c.policy)),
        }
    }
}

impl TryFrom<v1::CreateMapRequest> for CreateMap {
    type Error = ConvertError;
    fn try_from(c: v1::CreateMapRequest) -> Result<Self, ConvertError> {
        Ok(Self {
            policy: policy_from_wire(c.policy.as_ref())?,
            name: c.name,
        })
    }
}

/// One upload as sent: who, which, when, where, and the encoded raster (7,500 bit-packed
/// bytes, zstd-compressed when `zstd`; decoded and checked by the server).
#[derive(Debug, Clone, PartialEq)]
pub struct UploadRequest {
    /// Map name.
    pub map: String,
    /// Vehicle id.
    pub vehicle_id: String,
    /// Client-chosen id; retries reuse it.
    pub upload_id: String,
    /// Timestamp, ns since the Unix epoch.
    pub timestamp_ns: i64,
    /// Pose of the ego in the map frame.
    pub pose: Pose2,
    /// The encoded raster.
    pub raster: Bytes,
    /// Whether `raster` is zstd-compressed.
    pub zstd: bool,
    /// Whether `raster` is a compact update (DESIGN.md "Compact uploads") instead of a local
    /// raster.
    pub compact: bool,
}

impl UploadRequest {
    /// Bytes of the request's protobuf encoding: what the upload puts on the link besides the
    /// gRPC and HTTP/2 framing (5 + 9 bytes per message) and headers.
    pub fn encoded_len(&self) -> usize {
        prost::Message::encoded_len(&v1::UploadRequest::from(self.clone()))
    }
}

impl From<UploadRequest> for v1::UploadRequest {
    fn from(u: UploadRequest) -> Self {
        Self {
            map: u.map,
            vehicle_id: u.vehicle_id,
            upload_id: u.upload_id,
            timestamp_ns: u.timestamp_ns,
            pose: Some(u.pose.into()),
            raster: u.raster,
            zstd: u.zstd,
            compact: u.compact,
        }
    }
}

impl TryFrom<v1::UploadRequest> for UploadRequest {
    type Error = ConvertError;
    fn try_from(u: v1::UploadRequest) -> Result<Self, ConvertError> {
        Ok(Self {
            timestamp_ns: timestamp_from_wire(u.timestamp_ns)?,
            pose: pose_from_wire(u.pose.as_ref())?,
            map: u.map,
            vehicle_id: u.vehicle_id,
            upload_id: u.upload_id,
            raster: u.raster,
            zstd: u.zstd,
            compact: u.compact,
        })
    }
}

/// The server's answer to an upload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UploadAck {
    /// Commit sequence number.
    pub seq: u64,
    /// The id had been applied before; nothing changed.
    pub duplicate: bool,
}

impl From<UploadAck> for v1::UploadResponse {
    fn from(a: UploadAck) -> Self {
        Self {
            seq: a.seq,
            duplicate: a.duplicate,
        }
    }
}

impl From<v1::UploadResponse> for UploadAck {
    fn from(r: v1::UploadResponse) -> Self {
        Self {
            seq: r.seq,
            duplicate: r.duplicate,
        }
    }
}

/// Which tiles to fetch.
#[derive(Debug, Clone, PartialEq)]
pub enum TileSelector {
    /// Those covering the local window at a pose.
    Pose(Pose2),
    /// These.
    Keys(Vec<TileKey>),
}

/// A request for tiles: those selected whose version differs from the one held.
#[derive(Debug, Clone, PartialEq)]
pub struct TilesRequest {
    /// Map name.
    pub map: String,
    /// Which tiles.
    pub selector: TileSelector,
    /// Versions the client holds (a tile at that version is not sent again).
    pub have: Vec<(TileKey, u64)>,
}

fn key_from_wire(key: Option<&v1::TileKey>, field: &'static str) -> Result<TileKey, ConvertError> {
    key.map(TileKey::from).ok_or(ConvertError::Missing(field))
}

fn version_to_wire((key, version): (TileKey, u64)) -> v1::TileVersion {
    v1::TileVersion {
        key: Some(key.into()),
        version,
    }
}

fn version_from_wire(
    v: &v1::TileVersion,
    field: &'static str,
) -> Result<(TileKey, u64), ConvertError> {
    Ok((key_from_wire(v.key.as_ref(), field)?, v.version))
}

/// A tile `(key, version, zstd planes)` as a message.
fn tile_to_wire((key, version, data_zstd): (TileKey, u64, Bytes)) -> v1::Tile {
    v1::Tile {
        key: Some(key.into()),
        version,
        data_zstd,
    }
}

/// A tile message as `(key, version, zstd planes)`; its key is field `tiles.key`.
fn tile_from_wire(t: v1::Tile) -> Result<(TileKey, u64, Bytes), ConvertError> {
    Ok((
        key_from_wire(t.key.as_ref(), "tiles.key")?,
        t.version,
        t.data_zstd,
    ))
}

impl From<TilesRequest> for v1::GetTilesRequest {
    fn from(r: TilesRequest) -> Self {
        let selector = match r.selector {
            TileSelector::Pose(p) => Selector::Pose(p.into()),
            TileSelector::Keys(keys) => Selector::Tiles(v1::TileList {
                keys: keys.into_iter().map(Into::into).collect(),
            }),
        };
        Self {
            map: r.map,
            selector: Some(selector),
            have: r.have.into_iter().map(version_to_wire).collect(),
        }
    }
}

impl TryFrom<v1::GetTilesRequest> for TilesRequest {
    type Error = ConvertError;
    fn try_from(r: v1::GetTilesRequest) -> Result<Self, ConvertError> {
        let selector = match r.selector {
            Some(Selector::Pose(p)) => TileSelector::Pose(pose_from_wire(Some(&p))?),
            Some(Selector::Tiles(list)) => {
                TileSelector::Keys(list.keys.iter().map(TileKey::from).collect())
            }
            None => {
                return Err(ConvertError::Invalid {
                    field: "selector",
                    reason: "missing: give a pose or a tile list".into(),
                })
            }
        };
        // A held version without a key names nothing; it is ignored, as before.
        let have = r
            .have
            .iter()
            .filter_map(|h| h.key.as_ref().map(|k| (TileKey::from(k), h.version)))
            .collect();
        Ok(Self {
            map: r.map,
            selector,
            have,
        })
    }
}

/// Tiles the server sent: `(key, version, zstd planes)`, and every selected tile's version.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TilesReply {
    /// Tiles newer than the versions held.
    pub tiles: Vec<(TileKey, u64, Bytes)>,
    /// Current version of every selected tile (0 = never written).
    pub versions: Vec<(TileKey, u64)>,
}

impl From<TilesReply> for v1::GetTilesResponse {
    fn from(r: TilesReply) -> Self {
        Self {
            tiles: r.tiles.into_iter().map(tile_to_wire).collect(),
            versions: r.versions.into_iter().map(version_to_wire).collect(),
        }
    }
}

impl TryFrom<v1::GetTilesResponse> for TilesReply {
    type Error = ConvertError;
    fn try_from(r: v1::GetTilesResponse) -> Result<Self, ConvertError> {
        Ok(Self {
            tiles: r
                .tiles
                .into_iter()
                .map(tile_from_wire)
                .collect::<Result<_, ConvertError>>()?,
            versions: r
                .versions
                .iter()
                .map(|v| version_from_wire(v, "versions.key"))
                .collect::<Result<_, _>>()?,
        })
    }
}

/// A request for the raw values of a rectangle of global pixels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RegionRequest {
    /// Map name.
    pub map: String,
    /// First column.
    pub i0: i64,
    /// First row.
    pub j0: i64,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

impl From<RegionRequest> for v1::GetRegionRequest {
    fn from(r: RegionRequest) -> Self {
        Self {
            map: r.map,
            i0: r.i0,
            j0: r.j0,
            width: r.width,
            height: r.height,
        }
    }
}

impl From<v1::GetRegionRequest> for RegionRequest {
    fn from(r: v1::GetRegionRequest) -> Self {
        Self {
            map: r.map,
            i0: r.i0,
            j0: r.j0,
            width: r.width,
            height: r.height,
        }
    }
}

/// A region's values `[3, height, width]`, zstd-compressed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RegionReply {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// The compressed values.
    pub data_zstd: Bytes,
}

impl From<RegionReply> for v1::GetRegionResponse {
    fn from(r: RegionReply) -> Self {
        Self {
            width: r.width,
            height: r.height,
            data_zstd: r.data_zstd,
        }
    }
}

impl From<v1::GetRegionResponse> for RegionReply {
    fn from(r: v1::GetRegionResponse) -> Self {
        Self {
            width: r.width,
            height: r.height,
            data_zstd: r.data_zstd,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose() -> Pose2 {
        Pose2::new(1.5, -2.0, 0.25).unwrap()
    }

    #[test]
    fn messages_round_trip() {
        let map = MapInfo {
            name: "city".into(),
            policy: Policy::hrmapnet(),
            uploads: 3,
            tiles: 2,
            last_seq: 9,
            quarantined: None,
        };
        assert_eq!(MapInfo::try_from(v1::Map::from(map.clone())).unwrap(), map);
        let q = MapInfo::quarantined("bad".into(), "tile 0,0 is not zstd".into());
        assert_eq!(MapInfo::try_from(v1::Map::from(q.clone())).unwrap(), q);
        let create = CreateMap {
            name: "x".into(),
            policy: Policy::paper(),
        };
        let wire = v1::CreateMapRequest::from(create.clone());
        assert_eq!(CreateMap::try_from(wire).unwrap(), create);
        let up = UploadRequest {
            map: "city".into(),
            vehicle_id: "car".into(),
            upload_id: "car-1".into(),
            timestamp_ns: 5,
            pose: pose(),
            raster: Bytes::from_static(&[1, 2, 3]),
            zstd: true,
            compact: true,
        };
        let wire = v1::UploadRequest::from(up.clone());
        assert_eq!(UploadRequest::try_from(wire).unwrap(), up);
        for selector in [
            TileSelector::Pose(pose()),
            TileSelector::Keys(vec![TileKey::new(-1, 2)]),
        ] {
            let req = TilesRequest {
                map: "city".into(),
                selector,
                have: vec![(TileKey::new(0, 0), 4)],
            };
            let wire = v1::GetTilesRequest::from(req.clone());
            assert_eq!(TilesRequest::try_from(wire).unwrap(), req);
        }
        let reply = TilesReply {
            tiles: vec![(TileKey::new(3, -4), 7, Bytes::from_static(b"zz"))],
            versions: vec![(TileKey::new(3, -4), 7), (TileKey::new(0, 1), 0)],
        };
        let wire = v1::GetTilesResponse::from(reply.clone());
        assert_eq!(TilesReply::try_from(wire).unwrap(), reply);
    }

    #[test]
    fn bad_wire_messages_name_the_field() {
        let mut up = v1::UploadRequest {
            pose: None,
            ..Default::default()
        };
        let e = UploadRequest::try_from(up.clone()).unwrap_err();
        assert!(matches!(e, ConvertError::Missing("pose")), "{e}");
        up.pose = Some(pose().into());
        up.timestamp_ns = -1;
        let e = UploadRequest::try_from(up).unwrap_err().to_string();
        assert!(e.contains("timestamp_ns"), "{e}");
        let e = TilesRequest::try_from(v1::GetTilesRequest::default()).unwrap_err();
        assert!(e.to_string().contains("selector"), "{e}");
        let keyless = v1::GetTilesResponse {
            tiles: vec![v1::Tile::default()],
            versions: Vec::new(),
        };
        let e = TilesReply::try_from(keyless).unwrap_err();
        assert!(matches!(e, ConvertError::Missing("tiles.key")), "{e}");
    }
}

/// Every tile of a map with its version (`ListTiles`).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct TileVersions(pub Vec<(TileKey, u64)>);

impl From<TileVersions> for v1::ListTilesResponse {
    fn from(r: TileVersions) -> Self {
        Self {
            tiles: r.0.into_iter().map(version_to_wire).collect(),
        }
    }
}

impl TryFrom<v1::ListTilesResponse> for TileVersions {
    type Error = ConvertError;
    fn try_from(r: v1::ListTilesResponse) -> Result<Self, ConvertError> {
        Ok(Self(
            r.tiles
                .iter()
                .map(|v| version_from_wire(v, "tiles.key"))
                .collect::<Result<_, _>>()?,
        ))
    }
}

/// One message of an import stream: the new map (first message only) and tiles
/// `(key, version, zstd planes)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportChunk {
    /// The map to create (first message only).
    pub map: Option<CreateMap>,
    /// Tiles.
    pub tiles: Vec<(TileKey, u64, Bytes)>,
}

impl From<ImportChunk> for v1::ImportMapChunk {
    fn from(c: ImportChunk) -> Self {
        Self {
            map: c.map.map(Into::into),
            tiles: c.tiles.into_iter().map(tile_to_wire).collect(),
        }
    }
}

impl TryFrom<v1::ImportMapChunk> for ImportChunk {
    type Error = ConvertError;
    fn try_from(c: v1::ImportMapChunk) -> Result<Self, ConvertError> {
        Ok(Self {
            map: c.map.map(CreateMap::try_from).transpose()?,
            tiles: c
                .tiles
                .into_iter()
                .map(tile_from_wire)
                .collect::<Result<_, ConvertError>>()?,
        })
    }
}
