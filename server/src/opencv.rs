//! Runs OpenCV's hand–eye baseline (PnP and `calibrateHandEye`) for
//! [`crate::calibration::classical`]: the study script
//! `server/scripts/handeye.py`, embedded in the binary, in a Python process
//! with OpenCV's bindings (`server/scripts/requirements.txt` pins them). The
//! job goes in as JSON on standard input, the answer comes back on standard
//! output. This is the edge: a child process, nothing else.
//!
//! The interpreter is `$TABLETCAL_PYTHON` when set, else the private
//! environment `server/scripts/opencv.sh` makes (under
//! `~/.cache/tabletcal/`) when it exists, else `python3`.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

use crate::calibration::classical::{HandEyeAnswer, HandEyeJob};

/// The study script, as the binary carries it.
pub const SCRIPT: &str = include_str!("../scripts/handeye.py");

/// The pinned requirements, as the binary carries them.
pub const REQUIREMENTS: &str = include_str!("../scripts/requirements.txt");

/// The environment variable naming the Python interpreter to use.
pub const PYTHON_ENV: &str = "TABLETCAL_PYTHON";

/// The folder `server/scripts/opencv.sh` sets up (its name carries the
/// pinned OpenCV wheel version).
pub const VENV_NAME: &str = "opencv-4.10.0.84";

/// Exit status the script uses when OpenCV or numpy cannot be imported.
const EXIT_MISSING: i32 = 3;

/// Why OpenCV's answer could not be had.
#[derive(Debug, thiserror::Error)]
pub enum OpencvError {
    /// The interpreter could not be started.
    #[error(
        "could not run the Python interpreter {python:?} ({source}): install Python 3, or set \
         {PYTHON_ENV} to one that has OpenCV (server/scripts/opencv.sh sets one up)"
    )]
    NoPython {
        /// The interpreter tried.
        python: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The interpreter has no OpenCV (or numpy).
    #[error(
        "the Python interpreter {python:?} has no OpenCV: run server/scripts/opencv.sh (a \
         private environment with opencv-python-headless 4.10.0.84 from \
         server/scripts/requirements.txt), or `pip install -r server/scripts/requirements.txt`, \
         or set {PYTHON_ENV} to a Python that has cv2 ({message})"
    )]
    Missing {
        /// The interpreter tried.
        python: PathBuf,
        /// What the script said.
        message: String,
    },
    /// The script failed.
    #[error("OpenCV's hand-eye script failed ({status}): {message}")]
    Script {
        /// Its exit status.
        status: String,
        /// Its standard error.
        message: String,
    },
    /// The answer is not what the script promises.
    #[error("OpenCV's hand-eye script answered something unreadable: {0}")]
    Answer(String),
}

/// The interpreter to use (see the module doc).
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os(PYTHON_ENV).filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    let cache = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")));
    if let Some(c) = cache {
        let venv = c.join("tabletcal").join(VENV_NAME).join("venv/bin/python");
        if venv.exists() {
            return venv;
        }
    }
    PathBuf::from("python3")
}

/// Runs `job` through OpenCV with the interpreter [`python`] finds.
///
/// # Errors
/// See [`OpencvError`].
pub fn run(job: &HandEyeJob) -> Result<HandEyeAnswer, OpencvError> {
    run_with(&python(), job)
}

/// Runs `job` through OpenCV with `python`.
///
/// # Errors
/// See [`OpencvError`].
pub fn run_with(python: &std::path::Path, job: &HandEyeJob) -> Result<HandEyeAnswer, OpencvError> {
    let input = serde_json::to_vec(job).map_err(|e| OpencvError::Answer(e.to_string()))?;
    let mut child = Command::new(python)
        .arg("-c")
        .arg(SCRIPT)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|source| OpencvError::NoPython {
            python: python.to_path_buf(),
            source,
        })?;
    // The script reads all its input before it writes: writing first, then
    // waiting, cannot deadlock.
    if let Some(mut stdin) = child.stdin.take() {
        // A script that died early shows in its status below.
        let _ = stdin.write_all(&input);
    }
    let out = child
        .wait_with_output()
        .map_err(|source| OpencvError::NoPython {
            python: python.to_path_buf(),
            source,
        })?;
    let message = String::from_utf8_lossy(&out.stderr).trim().to_string();
    if out.status.code() == Some(EXIT_MISSING) {
        return Err(OpencvError::Missing {
            python: python.to_path_buf(),
            message,
        });
    }
    if !out.status.success() {
        return Err(OpencvError::Script {
            status: out.status.to_string(),
            message,
        });
    }
    serde_json::from_slice(&out.stdout).map_err(|e| OpencvError::Answer(e.to_string()))
}
