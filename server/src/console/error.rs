//! The console's refusals and failures: a sentence for the operator and what
//! kind of refusal it is. No HTTP here: the web layer (`http::console`) maps
//! each [`ErrorKind`] to a status code, as axum's error-handling example does.

use crate::session::SessionError;

/// What kind of refusal or failure a [`ConsoleError`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// The request itself is wrong (a malformed body, a landmark the layout
    /// does not have).
    Invalid,
    /// The cell is not in a state to do this (nothing recorded, busy, no
    /// touch yet…).
    Conflict,
    /// There is no such session, capture, calibration or check.
    NotFound,
    /// A device or the data directory is not there.
    Unavailable,
    /// A file or device failed.
    Internal,
}

/// A refusal or failure, with the words the console shows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConsoleError {
    /// What kind.
    pub kind: ErrorKind,
    /// What is wrong and what to do.
    pub message: String,
}

impl ConsoleError {
    fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }

    /// The cell is not in a state to do this (device missing, no touch…).
    pub fn conflict(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Conflict, message)
    }

    /// The request itself is wrong.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Invalid, message)
    }

    /// No such thing.
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::NotFound, message)
    }

    /// A file or device failed.
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Internal, message)
    }

    /// A device is not connected.
    pub fn unavailable(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Unavailable, message)
    }
}

impl std::fmt::Display for ConsoleError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ConsoleError {}

impl From<SessionError> for ConsoleError {
    fn from(e: SessionError) -> Self {
        match e {
            SessionError::NoSuchSession(_) => ConsoleError::not_found(e.to_string()),
            SessionError::NotReady(_) => ConsoleError::conflict(e.to_string()),
            _ => ConsoleError::internal(e.to_string()),
        }
    }
}
