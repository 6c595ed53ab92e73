//! Export: the session's samples as the versioned `dataset.json`, written
//! beside the captures (fsynced) and returned.

use super::{Console, ConsoleError, blocking, lock};

impl Console {
    /// Writes `dataset.json` beside the captures and returns its text.
    ///
    /// # Errors
    /// No such session, nothing to export, or the file cannot be written.
    pub async fn export(&self, session: &str) -> Result<String, ConsoleError> {
        let s = self.session(session)?;
        blocking(move || Ok(lock(&s).export()?)).await
    }
}
