//! Wire <-> domain conversions, each with a precise error.

use hrmap_core::{CoreError, Policy, PolicyKind, PolicyParams, Pose2, TileKey};

use crate::v1;

/// A wire message that does not convert to a domain value.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConvertError {
    /// A required field is absent.
    #[error("missing field '{0}'")]
    Missing(&'static str),
    /// A field with an invalid value.
    #[error("invalid field '{field}': {reason}")]
    Invalid {
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The core rejected the value.
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// Latest upload timestamp accepted, ns since the Unix epoch: 2100-01-01T00:00:00Z.
pub const MAX_TIMESTAMP_NS: i64 = 4_102_444_800_000_000_000;

/// A validated upload timestamp: ns since the Unix epoch, from 1970 to 2100.
pub fn timestamp_from_wire(timestamp_ns: i64) -> Result<i64, ConvertError> {
    if (0..=MAX_TIMESTAMP_NS).contains(&timestamp_ns) {
        Ok(timestamp_ns)
    } else {
        Err(ConvertError::Invalid {
            field: "timestamp_ns",
            reason: format!(
                "{timestamp_ns} is outside [0, {MAX_TIMESTAMP_NS}] (ns since 1970, before 2100)"
            ),
        })
    }
}

/// A validated pose from an optional wire pose.
pub fn pose_from_wire(pose: Option<&v1::Pose>) -> Result<Pose2, ConvertError> {
    let p = pose.ok_or(ConvertError::Missing("pose"))?;
    Ok(Pose2::new(p.x_m, p.y_m, p.yaw_rad)?)
}

impl From<Pose2> for v1::Pose {
    fn from(p: Pose2) -> Self {
        Self {
            x_m: p.x_m,
            y_m: p.y_m,
            yaw_rad: p.yaw_rad,
        }
    }
}

impl From<TileKey> for v1::TileKey {
    fn from(k: TileKey) -> Self {
        Self { tx: k.tx, ty: k.ty }
    }
}

impl From<&v1::TileKey> for TileKey {
    fn from(k: &v1::TileKey) -> Self {
        TileKey::new(k.tx, k.ty)
    }
}

fn u8_param(field: &'static str, v: u32) -> Result<u8, ConvertError> {
    u8::try_from(v).map_err(|_| ConvertError::Invalid {
        field,
        reason: format!("{v} is above 255"),
    })
}

/// A validated policy from the wire: an omitted `params` takes the rule's defaults.
/// An unknown `kind` number is an error (prost would read it as unspecified, i.e. paper).
pub fn policy_from_wire(policy: Option<&v1::Policy>) -> Result<Policy, ConvertError> {
    // Nothing said (no policy, or neither a kind nor parameters): the recommended preset.
    if policy.is_none_or(|p| p.kind == v1::PolicyKind::Unspecified as i32 && p.params.is_none()) {
        return Ok(Policy::recommended());
    }
    let kind = match policy.map(|p| v1::PolicyKind::try_from(p.kind)) {
        None | Some(Ok(v1::PolicyKind::Paper | v1::PolicyKind::Unspecified)) => PolicyKind::Paper,
        Some(Ok(v1::PolicyKind::Hrmapnet)) => PolicyKind::Hrmapnet,
        Some(Ok(v1::PolicyKind::Fresh)) => PolicyKind::Fresh,
        Some(Err(_)) => {
            return Err(ConvertError::Invalid {
                field: "policy.kind",
                reason: format!(
                    "unknown policy kind {} (expected 1 = paper, 2 = hrmapnet or 3 = fresh)",
                    policy.map_or(0, |p| p.kind)
                ),
            })
        }
    };
    let mut out = Policy::default_for(kind);
    if let Some(p) = policy.and_then(|p| p.params.as_ref()) {
        out.params = PolicyParams {
            initial: u8_param("policy.params.initial", p.initial)?,
            s_plus: u8_param("policy.params.s_plus", p.s_plus)?,
            s_minus: u8_param("policy.params.s_minus", p.s_minus)?,
            s_th: u8_param("policy.params.s_th", p.s_th)?,
            v_min: u8_param("policy.params.v_min", p.v_min)?,
            v_max: u8_param("policy.params.v_max", p.v_max)?,
        };
    }
    out.validate()?;
    Ok(out)
}

/// The wire form of a policy, with every parameter.
pub fn policy_to_wire(policy: &Policy) -> v1::Policy {
    let p = &policy.params;
    v1::Policy {
        kind: match policy.kind {
            PolicyKind::Paper => v1::PolicyKind::Paper,
            PolicyKind::Hrmapnet => v1::PolicyKind::Hrmapnet,
            PolicyKind::Fresh => v1::PolicyKind::Fresh,
        } as i32,
        params: Some(v1::PolicyParams {
            initial: p.initial.into(),
            s_plus: p.s_plus.into(),
            s_minus: p.s_minus.into(),
            s_th: p.s_th.into(),
            v_min: p.v_min.into(),
            v_max: p.v_max.into(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policy_round_trip_and_defaults() {
        let p = Policy::hrmapnet();
        assert_eq!(policy_from_wire(Some(&policy_to_wire(&p))).unwrap(), p);
        assert_eq!(policy_from_wire(None).unwrap(), Policy::evidence());
        let unspecified = v1::Policy {
            kind: v1::PolicyKind::Unspecified as i32,
            params: None,
        };
        assert_eq!(
            policy_from_wire(Some(&unspecified)).unwrap(),
            Policy::evidence()
        );
        let paper = v1::Policy {
            kind: v1::PolicyKind::Paper as i32,
            params: None,
        };
        assert_eq!(policy_from_wire(Some(&paper)).unwrap(), Policy::paper());
        let mut w = policy_to_wire(&p);
        w.params.as_mut().unwrap().s_plus = 300;
        assert!(policy_from_wire(Some(&w)).is_err());
        let mut unknown = policy_to_wire(&p);
        unknown.kind = 99;
        let e = policy_from_wire(Some(&unknown)).unwrap_err().to_string();
        assert!(e.contains("policy.kind") && e.contains("99"), "{e}");
    }

    #[test]
    fn timestamps_from_1970_to_2100() {
        assert_eq!(timestamp_from_wire(0).unwrap(), 0);
        assert!(timestamp_from_wire(MAX_TIMESTAMP_NS).is_ok());
        for bad in [i64::MIN, -1, MAX_TIMESTAMP_NS + 1, i64::MAX] {
            let e = timestamp_from_wire(bad).unwrap_err().to_string();
            assert!(e.contains("timestamp_ns"), "{e}");
        }
    }

    #[test]
    fn pose_validation() {
        assert!(matches!(
            pose_from_wire(None),
            Err(ConvertError::Missing("pose"))
        ));
        let bad = v1::Pose {
            x_m: f64::NAN,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        assert!(pose_from_wire(Some(&bad)).is_err());
    }
}
