//! Who may call what (`--auth`). With `tokens`, every gRPC call carries
//! `authorization: Bearer hrmap_<id>_<secret>` (HTTP: the same header for `/metrics` and tile
//! pictures); the token's row gives its role and scope:
//!
//! - `admin`: create maps, read every map (tokens are managed with `hrmap-server token`);
//! - `vehicle`: upload as its own vehicle id to the maps it lists (every map when none), and
//!   read those maps; an upload claiming another vehicle id is `PERMISSION_DENIED`;
//! - `reader`: read (map info, tiles, regions, pictures) the maps it lists, and the server's
//!   metrics and cluster state (as admin may; a vehicle may not).
//!
//! With `mtls`, the caller is the client certificate its connection presented (TLS with
//! `--client-ca`, [`crate::tls`]): the subject's OU names the role (`admin`, `reader`, or
//! `vehicle` when it has no OU), the CN is the vehicle id; a certificate may use every map.
//! Bearer tokens are not read in this mode.
//!
//! With auth on, upload ids are scoped by the authenticated vehicle (stored as
//! `<vehicle>/<upload_id>`), so no vehicle can take another's ids ahead of it.
//! `/healthz` and `/readyz` stay open.

mod tokens;

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

pub use tokens::{
    hash as tokens_hash, hex as tokens_hex, now_ns, parse_token, random_bytes as tokens_random,
    NewToken, Role, TokenRow, TOKEN_PREFIX,
};

use std::sync::Arc;

use crate::error::{Result, ServerError};
use crate::store::Store;
use crate::tls::PeerIdentity;

/// How long a verified token is trusted before its row is read again (so a revocation or an
/// expiry takes effect within this).
pub const TOKEN_CACHE_TTL: Duration = Duration::from_secs(2);

/// `--auth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthMode {
    /// No authentication (loopback, or `--auth off`).
    Off,
    /// Bearer tokens.
    Tokens,
    /// Client certificates signed by `--client-ca`.
    Mtls,
}

/// What a request brings to authenticate with.
#[derive(Debug, Clone, Default)]
pub struct Credentials {
    /// Its `authorization` header (metadata), when ASCII.
    pub authorization: Option<String>,
    /// The client certificate of its connection, when it presented one that chained to
    /// `--client-ca`.
    pub peer: Option<Arc<PeerIdentity>>,
}

/// What authenticated a principal.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// A bearer token, by id.
    Token(i64),
    /// A client certificate, by subject CN.
    Certificate(String),
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Token(id) => write!(f, "token {id}"),
            Self::Certificate(cn) => write!(f, "certificate '{cn}'"),
        }
    }
}

/// The caller of a request, once authenticated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The token or certificate it authenticated with.
    pub source: Source,
    /// Role.
    pub role: Role,
    /// The vehicle id bound to a vehicle token.
    pub vehicle_id: Option<String>,
    /// The maps it may use (None: every map).
    pub maps: Option<Vec<String>>,
}

/// What a call needs.
#[derive(Debug, Clone, Copy)]
pub enum Need<'a> {
    /// Create a map (admin).
    CreateMap,
    /// Read map `name` (any role within its scope).
    Read(&'a str),
    /// List maps (any role; the list is filtered by scope).
    List,
    /// The server's own state: `/metrics`, `/cluster` (reader or admin).
    Operations,
    /// Upload to map `name` as vehicle `vehicle_id` (a vehicle token bound to that id).
    Upload {
        /// Map.
        map: &'a str,
        /// The vehicle id the upload claims.
        vehicle_id: &'a str,
    },
}

impl Principal {
    /// Whether its scope includes map `name`.
    pub fn may_use(&self, name: &str) -> bool {
        self.maps
            .as_ref()
            .is_none_or(|maps| maps.iter().any(|m| m == name))
    }

    /// Ok when it may do `need`, else `PERMISSION_DENIED` saying why.
    pub fn check(&self, need: Need<'_>) -> Result<()> {
        let deny = |why: String| Err(ServerError::PermissionDenied(why));
        match need {
            Need::CreateMap if self.role != Role::Admin => deny(format!(
                "creating maps needs an admin token; {} is {}",
                self.source,
                self.role.as_str()
            )),
            Need::Operations if self.role == Role::Vehicle => deny(format!(
                "metrics and cluster state need a reader or admin token; {} is a vehicle's",
                self.source
            )),
            Need::CreateMap | Need::List | Need::Operations => Ok(()),
            Need::Read(map) if !self.may_use(map) => {
                deny(format!("{} may not use map '{map}'", self.source))
            }
            Need::Read(_) => Ok(()),
            Need::Upload { map, vehicle_id } => {
                if self.role != Role::Vehicle {
                    return deny(format!(
                        "uploads need a vehicle token; {} is {}",
                        self.source,
                        self.role.as_str()
                    ));
                }
                if !self.may_use(map) {
                    return deny(format!("{} may not upload to map '{map}'", self.source));
                }
                if self.vehicle_id.as_deref() != Some(vehicle_id) {
                    return deny(format!(
                        "{} is vehicle '{}', the upload claims vehicle '{vehicle_id}'",
                        self.source,
                        self.vehicle_id.as_deref().unwrap_or("")
                    ));
                }
                Ok(())
            }
        }
    }
}

/// Authenticates requests against the tokens in the store, with a short cache.
pub struct Authenticator {
    mode: AuthMode,
    store: Store,
    cache: Mutex<HashMap<String, (Principal, Instant)>>,
}

impl Authenticator {
    /// An authenticator for `mode`.
    pub fn new(mode: AuthMode, store: Store) -> Self {
        Self {
            mode,
            store,
            cache: Mutex::new(HashMap::new()),
        }
    }

    /// The mode.
    pub fn mode(&self) -> AuthMode {
        self.mode
    }

    /// The caller of a request with these credentials: None with auth off; with tokens,
    /// `UNAUTHENTICATED` without an `authorization` header, with a malformed, unknown, wrong,
    /// expired or revoked token; with mTLS, `UNAUTHENTICATED` without a client certificate or
    /// with one whose subject gives no role and id; then `need` is checked
    /// (`PERMISSION_DENIED`).
    pub async fn authorize(
        &self,
        credentials: &Credentials,
        need: Need<'_>,
    ) -> Result<Option<Principal>> {
        let principal = match self.mode {
            AuthMode::Off => return Ok(None),
            AuthMode::Tokens => {
                self.authenticate(credentials.authorization.as_deref())
                    .await?
            }
            AuthMode::Mtls => certificate_principal(credentials.peer.as_deref())?,
        };
        principal.check(need)?;
        Ok(Some(principal))
    }

    async fn authenticate(&self, authorization: Option<&str>) -> Result<Principal> {
        let unauth = |why: &str| ServerError::Unauthenticated(why.to_owned());
        let header = authorization
            .ok_or_else(|| unauth("no token: send 'authorization: Bearer <token>'"))?;
        let token = header
            .strip_prefix("Bearer ")
            .ok_or_else(|| unauth("the authorization header must be 'Bearer <token>'"))?
            .trim();
        if let Some((p, at)) = self
            .cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(token)
        {
            if at.elapsed() < TOKEN_CACHE_TTL {
                return Ok(p.clone());
            }
        }
        let (id, secret) = parse_token(token).ok_or_else(|| unauth("malformed token"))?;
        let row = self
            .store
            .token(id)
            .await?
            .ok_or_else(|| unauth("unknown token"))?;
        if !row.matches(&secret) {
            return Err(unauth("unknown token"));
        }
        let now = now_ns();
        if row.revoked_at_ns.is_some() {
            return Err(unauth(&format!("token {id} was revoked")));
        }
        if row.expires_at_ns.is_some_and(|e| e <= now) {
            return Err(unauth(&format!("token {id} has expired")));
        }
        let principal = Principal {
            source: Source::Token(row.id),
            role: row.role,
            vehicle_id: row.vehicle_id.clone(),
            maps: row.maps.clone(),
        };
        let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        if cache.len() > 100_000 {
            cache.clear();
        }
        cache.insert(token.to_owned(), (principal.clone(), Instant::now()));
        Ok(principal)
    }
}

/// The principal of a client certificate (`--auth mtls`): role from the subject's OU
/// (`admin`, `reader`, `vehicle`; none is `vehicle`), vehicle id from its CN, every map.
pub fn certificate_principal(peer: Option<&PeerIdentity>) -> Result<Principal> {
    let unauth = |why: String| ServerError::Unauthenticated(why);
    let peer = peer.ok_or_else(|| {
        unauth(
            "no client certificate: connect over TLS with a certificate signed by the \
             server's --client-ca"
                .into(),
        )
    })?;
    let cn = peer
        .common_name
        .as_deref()
        .filter(|cn| !cn.is_empty())
        .ok_or_else(|| unauth("the client certificate's subject has no common name (CN)".into()))?;
    let role = match peer.organizational_unit.as_deref() {
        None => Role::Vehicle,
        Some(ou) => Role::parse(ou).map_err(|_| {
            unauth(format!(
                "the client certificate's OU '{ou}' is not a role (admin, vehicle, reader)"
            ))
        })?,
    };
    Ok(Principal {
        source: Source::Certificate(cn.to_owned()),
        role,
        vehicle_id: (role == Role::Vehicle).then(|| cn.to_owned()),
        maps: None,
    })
}

/// The upload id as stored: scoped by the authenticated vehicle when there is one.
pub fn scoped_upload_id(principal: Option<&Principal>, upload_id: &str) -> String {
    match principal.and_then(|p| p.vehicle_id.as_deref()) {
        Some(vehicle) => format!("{vehicle}/{upload_id}"),
        None => upload_id.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicle(maps: Option<Vec<&str>>) -> Principal {
        Principal {
            source: Source::Token(7),
            role: Role::Vehicle,
            vehicle_id: Some("car-1".into()),
            maps: maps.map(|m| m.into_iter().map(String::from).collect()),
        }
    }

    #[test]
    fn each_role_may_do_what_it_should_and_no_more() {
        let v = vehicle(Some(vec!["boston"]));
        assert!(v
            .check(Need::Upload {
                map: "boston",
                vehicle_id: "car-1"
            })
            .is_ok());
        for bad in [
            Need::Upload {
                map: "boston",
                vehicle_id: "car-2",
            },
            Need::Upload {
                map: "paris",
                vehicle_id: "car-1",
            },
            Need::CreateMap,
            Need::Read("paris"),
        ] {
            let e = v.check(bad).unwrap_err();
            assert_eq!(e.code(), tonic::Code::PermissionDenied, "{bad:?}: {e}");
        }
        assert!(v.check(Need::Read("boston")).is_ok());
        let reader = Principal {
            role: Role::Reader,
            vehicle_id: None,
            ..vehicle(None)
        };
        assert!(reader.check(Need::Read("anything")).is_ok());
        assert!(reader.check(Need::Operations).is_ok());
        assert!(v.check(Need::Operations).is_err());
        assert!(reader
            .check(Need::Upload {
                map: "a",
                vehicle_id: "car-1"
            })
            .is_err());
        assert!(reader.check(Need::CreateMap).is_err());
        let admin = Principal {
            role: Role::Admin,
            ..reader.clone()
        };
        assert!(admin.check(Need::CreateMap).is_ok());
    }

    #[test]
    fn upload_ids_are_scoped_by_the_vehicle() {
        let v = vehicle(None);
        assert_eq!(scoped_upload_id(Some(&v), "x/1"), "car-1/x/1");
        assert_eq!(scoped_upload_id(None, "x/1"), "x/1");
    }

    #[test]
    fn a_certificate_names_its_role_by_ou_and_its_vehicle_by_cn() {
        let id = |cn: Option<&str>, ou: Option<&str>| PeerIdentity {
            common_name: cn.map(String::from),
            organizational_unit: ou.map(String::from),
        };
        let v = certificate_principal(Some(&id(Some("car-9"), None))).unwrap();
        assert_eq!(v.role, Role::Vehicle);
        assert_eq!(v.vehicle_id.as_deref(), Some("car-9"));
        assert_eq!(v.source.to_string(), "certificate 'car-9'");
        let admin = certificate_principal(Some(&id(Some("ops"), Some("admin")))).unwrap();
        assert_eq!((admin.role, admin.vehicle_id), (Role::Admin, None));
        for (bad, why) in [
            (None, "no client certificate"),
            (Some(id(None, None)), "no common name"),
            (Some(id(Some(""), None)), "no common name"),
            (Some(id(Some("x"), Some("root"))), "OU 'root' is not a role"),
        ] {
            let e = certificate_principal(bad.as_ref()).unwrap_err();
            assert_eq!(e.code(), tonic::Code::Unauthenticated);
            assert!(e.to_string().contains(why), "{e}");
        }
    }
}
