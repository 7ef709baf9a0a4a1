//! Tokens: `hrmap_<id>_<secret>`, the secret 32 random bytes from the operating system in
//! hex. The store keeps the id, the role and scope, a random 16-byte salt and
//! SHA-256(salt || secret); a presented token is checked in constant time.

use sha2::{Digest, Sha256};

use crate::error::{Result, ServerError};

/// The prefix of every token.
pub const TOKEN_PREFIX: &str = "hrmap_";

/// A token's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Create maps, read every map.
    Admin,
    /// Upload as its vehicle id to its maps, read them.
    Vehicle,
    /// Read its maps.
    Reader,
}

impl Role {
    /// The stored name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Admin => "admin",
            Self::Vehicle => "vehicle",
            Self::Reader => "reader",
        }
    }

    /// Parses a stored or given name.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "admin" => Ok(Self::Admin),
            "vehicle" => Ok(Self::Vehicle),
            "reader" => Ok(Self::Reader),
            other => Err(ServerError::InvalidArgument(format!(
                "role '{other}': use admin, vehicle or reader"
            ))),
        }
    }
}

/// A token to create.
#[derive(Debug, Clone)]
pub struct NewToken {
    /// Role.
    pub role: Role,
    /// The vehicle id (vehicle tokens only, required there).
    pub vehicle_id: Option<String>,
    /// The maps it may use (None: every map).
    pub maps: Option<Vec<String>>,
    /// Expiry, ns since the Unix epoch (None: never).
    pub expires_at_ns: Option<i64>,
}

impl NewToken {
    /// Checks the combination: a vehicle token names a vehicle id of `[A-Za-z0-9._-]`
    /// (1-128), other roles none; map names are valid.
    pub fn validate(&self) -> Result<()> {
        let bad = |why: String| Err(ServerError::InvalidArgument(why));
        match (&self.role, &self.vehicle_id) {
            (Role::Vehicle, None) => return bad("a vehicle token needs --vehicle-id".into()),
            (Role::Vehicle, Some(v)) => {
                let ok = !v.is_empty()
                    && v.len() <= 128
                    && v.chars()
                        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
                if !ok {
                    return bad(format!(
                        "vehicle id '{v}': use 1-128 letters, digits, '.', '_' or '-'"
                    ));
                }
            }
            (role, Some(_)) => {
                return bad(format!(
                    "--vehicle-id is for vehicle tokens, not {}",
                    role.as_str()
                ))
            }
            (_, None) => {}
        }
        if let Some(maps) = &self.maps {
            if maps.is_empty() {
                return bad("--maps lists no map".into());
            }
            for m in maps {
                crate::grpc::validate_map_name(m)?;
            }
        }
        Ok(())
    }
}

/// A stored token.
#[derive(Debug, Clone)]
pub struct TokenRow {
    /// Id.
    pub id: i64,
    /// Role.
    pub role: Role,
    /// Vehicle id of a vehicle token.
    pub vehicle_id: Option<String>,
    /// Scope (None: every map).
    pub maps: Option<Vec<String>>,
    /// Salt.
    pub salt: Vec<u8>,
    /// SHA-256(salt || secret).
    pub secret_sha256: Vec<u8>,
    /// Created, ns.
    pub created_at_ns: i64,
    /// Expiry, ns.
    pub expires_at_ns: Option<i64>,
    /// Revoked, ns.
    pub revoked_at_ns: Option<i64>,
}

impl TokenRow {
    /// Whether `secret` is this token's, comparing the hashes in constant time (`subtle`).
    pub fn matches(&self, secret: &[u8]) -> bool {
        use subtle::ConstantTimeEq;
        let got = hash(&self.salt, secret);
        bool::from(got.as_slice().ct_eq(self.secret_sha256.as_slice()))
    }
}

/// SHA-256(salt || secret).
pub fn hash(salt: &[u8], secret: &[u8]) -> Vec<u8> {
    let mut h = Sha256::new();
    h.update(salt);
    h.update(secret);
    h.finalize().to_vec()
}

/// `n` random bytes from the operating system.
pub fn random_bytes(n: usize) -> Result<Vec<u8>> {
    let mut buf = vec![0u8; n];
    getrandom::fill(&mut buf)
        .map_err(|e| ServerError::Serve(format!("the operating system's random source: {e}")))?;
    Ok(buf)
}

/// Lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `hrmap_<id>_<hex secret>` -> (id, secret bytes as given, i.e. the hex text).
pub fn parse_token(token: &str) -> Option<(i64, Vec<u8>)> {
    let rest = token.strip_prefix(TOKEN_PREFIX)?;
    let (id, secret) = rest.split_once('_')?;
    let id: i64 = id.parse().ok().filter(|&i| i > 0)?;
    if secret.len() != 64 || !secret.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    Some((id, secret.as_bytes().to_vec()))
}

/// Nanoseconds since the Unix epoch, now.
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_parse_and_match_only_their_secret() {
        let secret = hex(&random_bytes(32).unwrap());
        let token = format!("{TOKEN_PREFIX}12_{secret}");
        let (id, s) = parse_token(&token).unwrap();
        assert_eq!((id, s.as_slice()), (12, secret.as_bytes()));
        for bad in [
            "hrmap_12",
            "hrmap_x_00",
            "hrmap_0_",
            "other_12_00",
            &format!("hrmap_12_{}", &secret[1..]),
            &format!("hrmap_-1_{secret}"),
        ] {
            assert!(parse_token(bad).is_none(), "{bad}");
        }
        let salt = random_bytes(16).unwrap();
        let row = TokenRow {
            id,
            role: Role::Reader,
            vehicle_id: None,
            maps: None,
            secret_sha256: hash(&salt, secret.as_bytes()),
            salt,
            created_at_ns: 0,
            expires_at_ns: None,
            revoked_at_ns: None,
        };
        assert!(row.matches(secret.as_bytes()));
        let mut other = secret.clone().into_bytes();
        other[0] = if other[0] == b'a' { b'b' } else { b'a' };
        assert!(!row.matches(&other));
    }

    #[test]
    fn vehicle_tokens_need_a_plain_vehicle_id() {
        let t = |role, v: Option<&str>| NewToken {
            role,
            vehicle_id: v.map(String::from),
            maps: None,
            expires_at_ns: None,
        };
        assert!(t(Role::Vehicle, Some("car-1")).validate().is_ok());
        assert!(t(Role::Vehicle, None).validate().is_err());
        assert!(t(Role::Vehicle, Some("a/b")).validate().is_err());
        assert!(t(Role::Reader, Some("car-1")).validate().is_err());
        assert!(t(Role::Admin, None).validate().is_ok());
    }
}
