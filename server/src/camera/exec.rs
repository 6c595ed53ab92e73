//! `--camera exec:CMD`: an external grabber program as a [`FrameSource`].
//!
//! For each capture the daemon makes an empty folder and runs
//! `sh -c 'CMD "$1"' tabletcal-grabber FOLDER` — so the folder is CMD's last
//! argument — with `TABLETCAL_CAPTURE_DIR=FOLDER` in its environment as well.
//! The grabber writes a capture folder in the [`file`](super::file) layout
//! (`colour.png`, `depth.png`, `camera.json`) and exits 0. Anything else is a
//! [`CameraError::Grabber`] in words: it did not start, it ran past the time
//! limit (its whole process group is killed), it exited non-zero (with the
//! last lines it wrote on stderr), or its folder lacks a file or does not load.
//! A failed capture's folder and the grabber's log are kept for a look; a
//! good one is removed once read.
//!
//! This is the way to any camera tabletcal has no driver for: the SR300 with
//! librealsense 2.50 and its Python wrapper (`server/realsense/grab.py`), a
//! vendor SDK in another language, a ROS topic dumped to files.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use wait_timeout::ChildExt;

use super::file::{CAMERA_FILE, COLOUR_FILE, DEPTH_FILE};
use super::{CameraError, Frame, FrameSource};

/// Name of the grabber's stdout and stderr, beside each capture folder.
const LOG_SUFFIX: &str = "log";
/// Lines of the grabber's log quoted in an error.
const QUOTED_LINES: usize = 4;

/// What `--camera exec:CMD` runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExecSettings {
    /// The shell command; the capture folder is appended as its last argument.
    pub command: String,
    /// Longest a grabber may run before it is killed.
    pub timeout: Duration,
}

/// An external grabber program.
#[derive(Debug)]
pub struct ExecSource {
    settings: ExecSettings,
    /// Where each capture's folder is made.
    work: PathBuf,
    /// Captures made so far (names the folders).
    count: u64,
}

impl ExecSource {
    /// A source running `settings.command`, making capture folders in `work`
    /// (created if needed).
    ///
    /// # Errors
    /// [`CameraError::Grabber`] for an empty command, [`CameraError::Io`] when
    /// `work` cannot be created.
    pub fn new(settings: ExecSettings, work: PathBuf) -> Result<Self, CameraError> {
        if settings.command.trim().is_empty() {
            return Err(CameraError::Grabber(
                "exec: needs a command, e.g. --camera 'exec:python3 grab.py'".into(),
            ));
        }
        std::fs::create_dir_all(&work).map_err(|source| CameraError::Io {
            path: work.clone(),
            source,
        })?;
        Ok(Self {
            settings,
            work,
            count: 0,
        })
    }

    fn fail(&self, what: String) -> CameraError {
        CameraError::Grabber(format!("`{}` {what}", self.settings.command))
    }
}

/// The last few non-empty lines of a log file, joined with " / ".
fn last_lines(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let tail = &lines[lines.len().saturating_sub(QUOTED_LINES)..];
    tail.join(" / ")
}

fn said(log: &Path) -> String {
    match last_lines(log) {
        s if s.is_empty() => String::new(),
        s => format!("; it said: {s}"),
    }
}

/// Kills the grabber's whole process group (the shell and what it started).
fn kill_group(pid: u32) {
    if let Some(pid) = i32::try_from(pid)
        .ok()
        .and_then(rustix::process::Pid::from_raw)
    {
        // ESRCH (already gone) is fine.
        let _ = rustix::process::kill_process_group(pid, rustix::process::Signal::KILL);
    }
}

impl FrameSource for ExecSource {
    fn describe(&self) -> String {
        format!(
            "grabber `{}` (time limit {:.0} s)",
            self.settings.command,
            self.settings.timeout.as_secs_f64()
        )
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        use std::os::unix::process::CommandExt;

        self.count += 1;
        let dir = self.work.join(format!("capture-{:04}", self.count));
        let log = self
            .work
            .join(format!("capture-{:04}.{LOG_SUFFIX}", self.count));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(|source| CameraError::Io {
                path: dir.clone(),
                source,
            })?;
        }
        std::fs::create_dir_all(&dir).map_err(|source| CameraError::Io {
            path: dir.clone(),
            source,
        })?;
        let out = File::create(&log).map_err(|source| CameraError::Io {
            path: log.clone(),
            source,
        })?;
        let err = out.try_clone().map_err(|source| CameraError::Io {
            path: log.clone(),
            source,
        })?;
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(format!("{} \"$1\"", self.settings.command))
            .arg("tabletcal-grabber")
            .arg(&dir)
            .env("TABLETCAL_CAPTURE_DIR", &dir)
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            // Its own process group, so a time-out kills what it started too.
            .process_group(0)
            .spawn()
            .map_err(|e| self.fail(format!("could not be started: {e}")))?;
        let status = match child.wait_timeout(self.settings.timeout) {
            Ok(Some(status)) => status,
            Ok(None) => {
                kill_group(child.id());
                let _ = child.wait();
                return Err(self.fail(format!(
                    "did not finish within {:.1} s and was stopped (raise --camera-timeout if it is just slow; log: {}){}",
                    self.settings.timeout.as_secs_f64(),
                    log.display(),
                    said(&log)
                )));
            }
            Err(e) => {
                kill_group(child.id());
                let _ = child.wait();
                return Err(self.fail(format!("could not be waited for: {e}")));
            }
        };
        if !status.success() {
            let code = match status.code() {
                Some(127) => "exit status 127: command not found".to_owned(),
                Some(c) => format!("exit status {c}"),
                None => "killed by a signal".to_owned(),
            };
            return Err(self.fail(format!("failed ({code}){}", said(&log))));
        }
        let missing: Vec<&str> = [COLOUR_FILE, DEPTH_FILE, CAMERA_FILE]
            .into_iter()
            .filter(|f| !dir.join(f).is_file())
            .collect();
        if !missing.is_empty() {
            return Err(self.fail(format!(
                "exited 0 but did not write {} in {} (a capture folder has colour.png, depth.png and camera.json){}",
                missing.join(", "),
                dir.display(),
                said(&log)
            )));
        }
        let frame = super::file::load(&dir)
            .map_err(|e| self.fail(format!("wrote a capture that does not load: {e}")))?;
        // Read: the daemon saves its own copy with the session.
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_file(&log);
        Ok(frame)
    }
}
