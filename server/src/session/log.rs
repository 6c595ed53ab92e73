//! The durable append-only log under a session: one JSON value per line,
//! each line written and fsynced (file, and the directory when the file was
//! created) before [`Log::append`] returns. Also the atomic whole-file write
//! ([`write_atomic`]) used for everything else a session keeps.
//!
//! A crash can only cut the last line short (appends are sequential and each
//! is synced before the next starts), so [`Log::open`] drops an unterminated
//! last line and truncates it away; an unreadable line that *is* terminated is
//! corruption and refuses the open, so nothing recorded is ever discarded
//! silently. Blocking file I/O: call it from a blocking thread.

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Why a log or a session file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The operating system refused.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: io::Error,
    },
    /// A complete line of the log is not a valid entry.
    #[error("{}: line {line} is not a valid entry ({message}); the file was left as it is", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What the parser said.
        message: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> LogError + '_ {
    move |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Fsyncs a directory so that a file created or renamed in it survives a crash.
///
/// # Errors
/// [`LogError::Io`].
pub fn sync_dir(dir: &Path) -> Result<(), LogError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}

/// Writes `bytes` to `path` atomically and durably: a temporary file beside
/// it, fsync, rename over `path`, fsync the directory.
///
/// # Errors
/// [`LogError::Io`] naming the file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), LogError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp"));
    {
        let mut f = File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(bytes).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(io_err(path))?;
    sync_dir(dir)
}

/// Fsyncs an existing file (for files written by other modules, e.g. PNGs).
///
/// # Errors
/// [`LogError::Io`].
pub fn sync_file(path: &Path) -> Result<(), LogError> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io_err(path))
}

/// An open append-only log of `T`s.
#[derive(Debug)]
pub struct Log {
    path: PathBuf,
    file: File,
}

impl Log {
    /// Opens (creating if needed) the log at `path` and returns it with every
    /// entry in it. A torn last line (no newline) is dropped and cut off.
    ///
    /// # Errors
    /// [`LogError::Io`], or [`LogError::Corrupt`] for a complete line that does
    /// not parse.
    pub fn open<T: DeserializeOwned>(path: &Path) -> Result<(Self, Vec<T>), LogError> {
        let existed = path.exists();
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(io_err(path))?;
        if !existed {
            file.sync_all().map_err(io_err(path))?;
            sync_dir(path.parent().unwrap_or(Path::new(".")))?;
        }
        let mut bytes = Vec::new();
        file.seek(SeekFrom::Start(0)).map_err(io_err(path))?;
        file.read_to_end(&mut bytes).map_err(io_err(path))?;
        let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let mut entries = Vec::new();
        for (i, line) in bytes[..complete].split(|&b| b == b'\n').enumerate() {
            if line.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            let entry = serde_json::from_slice(line).map_err(|e| LogError::Corrupt {
                path: path.to_path_buf(),
                line: i + 1,
                message: e.to_string(),
            })?;
            entries.push(entry);
        }
        if complete < bytes.len() {
            // The crash cut this append short: it was never acknowledged.
            file.set_len(complete as u64).map_err(io_err(path))?;
            file.sync_all().map_err(io_err(path))?;
        }
        Ok((
            Self {
                path: path.to_path_buf(),
                file,
            },
            entries,
        ))
    }

    /// Appends `entry` as one line and fsyncs; returns the entry as it will be
    /// read back (parsed from the bytes written, so a resumed session holds
    /// bit-for-bit the same values as one that never stopped).
    ///
    /// # Errors
    /// [`LogError::Io`]; the entry is then not recorded.
    pub fn append<T: Serialize + DeserializeOwned>(&mut self, entry: &T) -> Result<T, LogError> {
        let mut line = serde_json::to_vec(entry).map_err(|e| LogError::Io {
            path: self.path.clone(),
            source: io::Error::other(e),
        })?;
        let back: T = serde_json::from_slice(&line).map_err(|e| LogError::Io {
            path: self.path.clone(),
            source: io::Error::other(e),
        })?;
        line.push(b'\n');
        self.file.write_all(&line).map_err(io_err(&self.path))?;
        self.file.sync_data().map_err(io_err(&self.path))?;
        Ok(back)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("tabletcal-log-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn entries_survive_reopening_and_a_torn_tail_is_cut() {
        let d = tmp("torn");
        let p = d.join("log.jsonl");
        let (mut log, v) = Log::open::<Vec<f64>>(&p).unwrap();
        assert!(v.is_empty());
        log.append(&vec![1.0, 0.1 + 0.2]).unwrap();
        log.append(&vec![2.5]).unwrap();
        drop(log);
        // A crash mid-append.
        let mut f = OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(b"[3.0, 4").unwrap();
        drop(f);
        let (mut log, v) = Log::open::<Vec<f64>>(&p).unwrap();
        assert_eq!(v, vec![vec![1.0, 0.1 + 0.2], vec![2.5]]);
        log.append(&vec![5.0]).unwrap();
        let (_, v) = Log::open::<Vec<f64>>(&p).unwrap();
        assert_eq!(v.len(), 3);
        assert_eq!(v[2], vec![5.0]);
    }

    #[test]
    fn a_corrupt_complete_line_refuses_the_open_and_keeps_the_file() {
        let d = tmp("corrupt");
        let p = d.join("log.jsonl");
        std::fs::write(&p, b"[1.0]\nnot json\n[2.0]\n").unwrap();
        let err = Log::open::<Vec<f64>>(&p).unwrap_err();
        assert!(matches!(err, LogError::Corrupt { line: 2, .. }), "{err}");
        assert_eq!(std::fs::read(&p).unwrap(), b"[1.0]\nnot json\n[2.0]\n");
    }

    #[test]
    fn atomic_write_replaces_the_whole_file() {
        let d = tmp("atomic");
        let p = d.join("x.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        assert!(!d.join(".x.json.tmp").exists());
    }
}
