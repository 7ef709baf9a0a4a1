//! A condition that stops the server: raised where continuing could serve a map that differs
//! from the one on disk (a commit whose outcome is unknown and not resolved, a pipeline task
//! that died); `run` returns an error with it.

use std::sync::Arc;

use tokio::sync::watch;

/// The server's fatal condition, raised at most once.
#[derive(Clone)]
pub struct Fatal(Arc<watch::Sender<Option<String>>>);

impl Default for Fatal {
    fn default() -> Self {
        Self(Arc::new(watch::channel(None).0))
    }
}

impl Fatal {
    /// Raises the condition with its reason (the first reason is kept).
    pub fn raise(&self, reason: impl Into<String>) {
        let reason = reason.into();
        tracing::error!(%reason, "fatal: the server stops");
        self.0.send_if_modified(|r| {
            if r.is_none() {
                *r = Some(reason);
                true
            } else {
                false
            }
        });
    }

    /// Whether the condition was raised.
    pub fn is_raised(&self) -> bool {
        self.0.borrow().is_some()
    }

    /// Waits until the condition is raised; returns its reason.
    pub async fn wait(&self) -> String {
        let mut rx = self.0.subscribe();
        let reason = match rx.wait_for(Option::is_some).await {
            Ok(r) => r.clone().unwrap_or_default(),
            // The sender lives in `self`: never dropped while waiting.
            Err(_) => String::new(),
        };
        reason
    }
}
