//! The camera flags that `tabletcal serve` and `tabletcal camera-check` share:
//! `--camera SOURCE` and the RealSense and grabber settings, turned into a
//! [`CameraSpec`].

use std::time::Duration;

use crate::camera::exec::ExecSettings;
use crate::camera::realsense_settings::{self, Emitter, Exposure, RealSenseSettings};
use crate::camera::source::{CameraSpec, SourceArg};

/// The camera flags.
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArgs {
    /// Where frames come from: `files:DIR` plays saved capture folders (DIR
    /// itself, or each of its subfolders in name order; the capture layout:
    /// colour.png, depth.png, camera.json); `realsense` opens the RealSense
    /// camera plugged in (D405/D415/D435 through librealsense 2.56; needs a
    /// build with `--features realsense`), `realsense:SERIAL` the one with
    /// that serial number; `bag:FILE.bag` plays a RealSense recording
    /// through the SDK; `exec:COMMAND` runs COMMAND for every frame with an
    /// empty folder as its last argument, where it writes a capture (e.g.
    /// `exec:python3 server/realsense/grab.py`, any camera, any SDK).
    #[arg(long = "camera", id = "camera", value_name = "SOURCE")]
    pub source: Option<SourceArg>,

    /// RealSense colour and depth stream size, WIDTHxHEIGHT.
    #[arg(long, value_name = "WxH", default_value = "640x480", value_parser = parse_size)]
    pub camera_size: (u32, u32),

    /// RealSense frame rate, frames per second.
    #[arg(long, value_name = "FPS", default_value_t = 30)]
    pub camera_fps: u32,

    /// RealSense colour exposure: `auto`, or the colour sensor's exposure in
    /// its own units (D415/D435 RGB camera: 100 µs steps, 1–10000, so 156 is
    /// 15.6 ms; D405: µs). Fixed exposure keeps one-pixel landmarks from
    /// being washed out by a bright screen.
    #[arg(long, value_name = "auto|N", default_value = "auto", value_parser = realsense_settings::parse_exposure)]
    pub exposure: Exposure,

    /// RealSense IR projector (D415/D435): `on` gives stereo depth texture on
    /// the plain screen, `off` keeps its dot pattern off the tablet. Default:
    /// as the camera has it.
    #[arg(long, value_name = "on|off")]
    pub emitter: Option<EmitterArg>,

    /// Time limit of one frame, seconds: an `exec:` grabber is stopped after
    /// it, a RealSense is given this long to deliver.
    #[arg(long, value_name = "SECONDS", default_value_t = 20.0)]
    pub camera_timeout: f64,
}

/// `--emitter` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EmitterArg {
    /// Projector on.
    On,
    /// Projector off.
    Off,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("{s:?} is not a size: give WIDTHxHEIGHT, e.g. 640x480");
    let (w, h) = s.split_once(['x', 'X', '×']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

impl CameraArgs {
    /// The camera these flags name (`None` without `--camera`).
    ///
    /// # Errors
    /// A sentence naming the bad flag.
    pub fn spec(&self) -> anyhow::Result<Option<CameraSpec>> {
        if !(self.camera_timeout.is_finite() && self.camera_timeout > 0.0) {
            anyhow::bail!(
                "--camera-timeout must be a positive number of seconds, not {}",
                self.camera_timeout
            );
        }
        if self.camera_fps == 0 {
            anyhow::bail!("--camera-fps must be at least 1");
        }
        let timeout = Duration::from_secs_f64(self.camera_timeout);
        Ok(self.source.as_ref().map(|source| match source {
            SourceArg::Files(dir) => CameraSpec::Files(dir.clone()),
            SourceArg::Exec(command) => CameraSpec::Exec(ExecSettings {
                command: command.clone(),
                timeout,
            }),
            SourceArg::RealSense(device) => CameraSpec::RealSense(RealSenseSettings {
                device: device.clone(),
                width: self.camera_size.0,
                height: self.camera_size.1,
                fps: self.camera_fps,
                exposure: self.exposure,
                emitter: match self.emitter {
                    None => Emitter::Unchanged,
                    Some(EmitterArg::On) => Emitter::On,
                    Some(EmitterArg::Off) => Emitter::Off,
                },
                frame_timeout: timeout,
            }),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_bad_ones_say_what_is_wanted() {
        assert_eq!(parse_size("640x480"), Ok((640, 480)));
        assert_eq!(parse_size("1280×720"), Ok((1280, 720)));
        for bad in ["640", "0x480", "axb", "640x"] {
            assert!(
                parse_size(bad).unwrap_err().contains("WIDTHxHEIGHT"),
                "{bad}"
            );
        }
    }
}
