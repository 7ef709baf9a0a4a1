//! The renderer's error type.

/// What can go wrong building a scene or rendering it.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A bad setting: an unknown preset or rig, a parameter out of range.
    #[error("{0}")]
    Config(String),
    /// The scene has nothing to draw, or an element is malformed.
    #[error("scene: {0}")]
    Scene(String),
}

/// The renderer's result type.
pub type Result<T, E = RenderError> = std::result::Result<T, E>;
