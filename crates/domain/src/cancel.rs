//! Cooperative cancellation for long computations (deadlines, client disconnects).
//!
//! The domain checks a [`Cancel`] at coarse points (per joint action, every few thousand
//! link states) so that a gRPC deadline actually stops the work instead of letting it run
//! on after the client has gone.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Why a computation stopped early.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Interrupted {
    /// The deadline passed.
    #[error("deadline exceeded")]
    DeadlineExceeded,
    /// The flag was raised.
    #[error("cancelled")]
    Cancelled,
}

/// A deadline plus a flag that another thread may raise.
#[derive(Debug, Clone, Default)]
pub struct Cancel {
    deadline: Option<Instant>,
    flag: Option<Arc<AtomicBool>>,
}

impl Cancel {
    /// Never cancels.
    pub fn never() -> Self {
        Self::default()
    }

    /// Cancels once `deadline` has passed.
    pub fn with_deadline(deadline: Instant) -> Self {
        Self {
            deadline: Some(deadline),
            flag: None,
        }
    }

    /// Also cancels when `flag` is set (e.g. the request future was dropped).
    pub fn with_flag(mut self, flag: Arc<AtomicBool>) -> Self {
        self.flag = Some(flag);
        self
    }

    /// `Err` once the deadline has passed or the flag is set.
    pub fn check(&self) -> Result<(), Interrupted> {
        if let Some(flag) = &self.flag
            && flag.load(Ordering::Relaxed)
        {
            return Err(Interrupted::Cancelled);
        }
        if let Some(deadline) = self.deadline
            && Instant::now() >= deadline
        {
            return Err(Interrupted::DeadlineExceeded);
        }
        Ok(())
    }
}
