//! The `--camera` value and opening it: saved capture folders, a RealSense
//! camera (the only one, or by serial number), a RealSense `.bag` recording,
//! or an external grabber. [`open`] turns a [`CameraSpec`] into a
//! [`FrameSource`]; a RealSense comes wrapped in [`Reopening`], so a camera
//! that is unplugged at start (or later) is opened again at the next capture
//! instead of stopping the daemon.

use std::path::PathBuf;

use super::exec::{ExecSettings, ExecSource};
use super::file::CAMERA_FILE;
use super::realsense_settings::{RealSenseDevice, RealSenseSettings};
use super::{CameraError, FileSource, Frame, FrameSource};

/// Where frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraSpec {
    /// Saved capture folders: the folder itself, or each of its subfolders
    /// that holds a `camera.json`, in name order.
    Files(PathBuf),
    /// A RealSense camera or recording.
    RealSense(RealSenseSettings),
    /// An external grabber.
    Exec(ExecSettings),
}

/// The `--camera` syntax, for help texts and errors.
pub const SYNTAX: &str = "files:DIR, realsense, realsense:SERIAL, bag:FILE.bag or exec:COMMAND";

/// The source kind of a `--camera` value, before the other flags are added.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceArg {
    /// `files:DIR`.
    Files(PathBuf),
    /// `realsense`, `realsense:SERIAL` or `bag:FILE`.
    RealSense(RealSenseDevice),
    /// `exec:COMMAND`.
    Exec(String),
}

impl std::str::FromStr for SourceArg {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || format!("{s:?} is not a camera source: use {SYNTAX}");
        if s == "realsense" {
            return Ok(Self::RealSense(RealSenseDevice::First));
        }
        let (kind, rest) = s.split_once(':').ok_or_else(bad)?;
        if rest.trim().is_empty() {
            return Err(bad());
        }
        match kind {
            "files" => Ok(Self::Files(PathBuf::from(rest))),
            "realsense" => Ok(Self::RealSense(RealSenseDevice::Serial(rest.to_owned()))),
            "bag" => Ok(Self::RealSense(RealSenseDevice::Recording(PathBuf::from(
                rest,
            )))),
            "exec" => Ok(Self::Exec(rest.to_owned())),
            _ => Err(bad()),
        }
    }
}

/// The capture folders `--camera files:DIR` plays.
///
/// # Errors
/// [`CameraError::Invalid`] naming the folder that cannot be read or holds
/// no capture.
pub fn capture_folders(dir: &std::path::Path) -> Result<Vec<PathBuf>, CameraError> {
    if dir.join(CAMERA_FILE).exists() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| {
            CameraError::Invalid(format!(
                "--camera files:{}: cannot read the folder ({e})",
                dir.display()
            ))
        })?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.join(CAMERA_FILE).exists())
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        return Err(CameraError::Invalid(format!(
            "--camera files:{}: no capture folder (with camera.json) there",
            dir.display()
        )));
    }
    Ok(dirs)
}

/// Opens the source. A RealSense that cannot be opened yet is not an error
/// here: the returned [`Reopening`] tries again at each capture, and the
/// reason is in the second value (one sentence, for the operator).
///
/// # Errors
/// Folders that hold no capture, an exec source that cannot make its folder.
pub fn open(
    spec: &CameraSpec,
    work: &std::path::Path,
) -> Result<(Box<dyn FrameSource>, Option<String>), CameraError> {
    match spec {
        CameraSpec::Files(dir) => Ok((Box::new(FileSource::new(capture_folders(dir)?)?), None)),
        CameraSpec::Exec(settings) => Ok((
            Box::new(ExecSource::new(settings.clone(), work.join("grabber"))?),
            None,
        )),
        CameraSpec::RealSense(settings) => {
            let mut source = Reopening::new(settings.clone());
            let problem = source.try_open().err().map(|e| e.to_string());
            Ok((Box::new(source), problem))
        }
    }
}

/// A RealSense opened when first needed and again after it failed.
pub struct Reopening {
    settings: RealSenseSettings,
    open: Option<Box<dyn FrameSource>>,
    last_error: Option<String>,
}

impl std::fmt::Debug for Reopening {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reopening")
            .field("settings", &self.settings)
            .field("open", &self.open.as_ref().map(|s| s.describe()))
            .field("last_error", &self.last_error)
            .finish()
    }
}

impl Reopening {
    /// Not opened yet.
    pub fn new(settings: RealSenseSettings) -> Self {
        Self {
            settings,
            open: None,
            last_error: None,
        }
    }

    /// Opens the device if it is not open.
    ///
    /// # Errors
    /// Why it could not be opened.
    pub fn try_open(&mut self) -> Result<&mut Box<dyn FrameSource>, CameraError> {
        if self.open.is_none() {
            match open_realsense(&self.settings) {
                Ok(source) => {
                    self.last_error = None;
                    self.open = Some(source);
                }
                Err(e) => {
                    self.last_error = Some(e.to_string());
                    return Err(e);
                }
            }
        }
        Ok(self.open.as_mut().expect("opened above"))
    }
}

impl FrameSource for Reopening {
    fn describe(&self) -> String {
        match (&self.open, &self.last_error) {
            (Some(source), _) => source.describe(),
            (None, Some(e)) => format!("RealSense, not connected ({e})"),
            (None, None) => "RealSense, not opened yet".to_owned(),
        }
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        let result = self.try_open()?.capture();
        if let Err(e @ (CameraError::Device(_) | CameraError::NotConnected(_))) = &result {
            // Unplugged or stuck: open it afresh next time.
            self.last_error = Some(e.to_string());
            self.open = None;
        }
        result
    }
}

#[cfg(feature = "realsense")]
fn open_realsense(settings: &RealSenseSettings) -> Result<Box<dyn FrameSource>, CameraError> {
    Ok(Box::new(super::realsense::RealSense::open(settings)?))
}

#[cfg(not(feature = "realsense"))]
fn open_realsense(_: &RealSenseSettings) -> Result<Box<dyn FrameSource>, CameraError> {
    Err(CameraError::NotConnected(
        "this tabletcal was built without RealSense support: build it with `--features realsense` (README, \"Cameras\"), or use --camera exec: with a grabber".into(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_source_kind_parses_and_a_bad_one_is_refused_with_the_syntax() {
        assert_eq!(
            "files:caps".parse(),
            Ok(SourceArg::Files(PathBuf::from("caps")))
        );
        assert_eq!(
            "realsense".parse(),
            Ok(SourceArg::RealSense(RealSenseDevice::First))
        );
        assert_eq!(
            "realsense:817612070123".parse(),
            Ok(SourceArg::RealSense(RealSenseDevice::Serial(
                "817612070123".into()
            )))
        );
        assert_eq!(
            "bag:/tmp/a.bag".parse(),
            Ok(SourceArg::RealSense(RealSenseDevice::Recording(
                PathBuf::from("/tmp/a.bag")
            )))
        );
        assert_eq!(
            "exec:python3 grab.py --serial 1".parse(),
            Ok(SourceArg::Exec("python3 grab.py --serial 1".into()))
        );
        for bad in ["webcam", "files:", "exec: ", "usb:0", "realsense:"] {
            let err = bad.parse::<SourceArg>().unwrap_err();
            assert!(err.contains(SYNTAX), "{bad}: {err}");
        }
    }

    #[cfg(not(feature = "realsense"))]
    #[test]
    fn a_realsense_in_a_build_without_the_driver_is_not_connected_and_says_why() {
        let dir = std::env::temp_dir();
        let spec = CameraSpec::RealSense(RealSenseSettings::default());
        let (mut source, problem) = open(&spec, &dir).unwrap();
        let problem = problem.unwrap();
        assert!(problem.contains("--features realsense"), "{problem}");
        assert!(
            source.describe().contains("not connected"),
            "{}",
            source.describe()
        );
        let err = source.capture().unwrap_err();
        assert!(matches!(err, CameraError::NotConnected(_)), "{err}");
    }
}
