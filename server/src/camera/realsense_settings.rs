//! What a RealSense camera is asked to do (device, streams, exposure, emitter)
//! and the RealSense knowledge that needs no SDK: choosing a device among those
//! plugged in, and the sentences for the ways a camera fails to start (no
//! device, an unknown serial number, a USB 2 link, a stream the device does not
//! offer, a setting outside the sensor's range).
//!
//! Compiled in every build: the command line parses these settings whether or
//! not the `realsense` feature is on, and the device code (`realsense`, behind
//! the feature) only calls the functions here. Pure: no SDK, no I/O.

use std::path::PathBuf;
use std::time::Duration;

/// Which device to stream from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RealSenseDevice {
    /// The only camera plugged in (the first, when there are several).
    First,
    /// The camera with this serial number (as `rs-enumerate-devices` prints it).
    Serial(String),
    /// A `.bag` recording (realsense-viewer's, or the SDK recorder's), played
    /// back by the SDK's playback device, in a loop.
    Recording(PathBuf),
}

/// The colour sensor's exposure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Exposure {
    /// The sensor's auto-exposure.
    Auto,
    /// A fixed value in the sensor's own units (`RS2_OPTION_EXPOSURE`;
    /// librealsense reports the range when a value is outside it).
    Manual(f32),
}

/// The depth sensor's IR projector (D415, D435; the D405 has none).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Emitter {
    /// Leave it as the device has it (on, for a D415/D435 after power-up).
    Unchanged,
    /// Projector on: texture for stereo depth on the plain screen.
    On,
    /// Projector off: no IR dots on the tablet.
    Off,
}

/// Everything `--camera realsense…` configures.
#[derive(Debug, Clone, PartialEq)]
pub struct RealSenseSettings {
    /// Which device.
    pub device: RealSenseDevice,
    /// Colour and depth stream width, px (ignored for a recording).
    pub width: u32,
    /// Colour and depth stream height, px (ignored for a recording).
    pub height: u32,
    /// Frames per second (ignored for a recording).
    pub fps: u32,
    /// The colour sensor's exposure.
    pub exposure: Exposure,
    /// The IR projector.
    pub emitter: Emitter,
    /// Longest wait for a frame set.
    pub frame_timeout: Duration,
}

impl Default for RealSenseSettings {
    /// The first camera, 640×480 at 30 fps, auto-exposure, emitter unchanged,
    /// 5 s for a frame.
    fn default() -> Self {
        Self {
            device: RealSenseDevice::First,
            width: 640,
            height: 480,
            fps: 30,
            exposure: Exposure::Auto,
            emitter: Emitter::Unchanged,
            frame_timeout: Duration::from_secs(5),
        }
    }
}

/// A connected device as librealsense lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    /// "Intel RealSense D435".
    pub name: String,
    /// The serial number.
    pub serial: String,
    /// The USB link, "3.2", "2.1"; empty when the device does not say.
    pub usb: String,
}

impl DeviceInfo {
    /// "Intel RealSense D435 (serial 123456789, USB 3.2)".
    pub fn label(&self) -> String {
        if self.usb.is_empty() {
            format!("{} (serial {})", self.name, self.serial)
        } else {
            format!("{} (serial {}, USB {})", self.name, self.serial, self.usb)
        }
    }

    /// True when the device reports a USB 2 link (where the D4xx cameras
    /// offer only low rates, or no colour and depth together).
    pub fn on_usb2(&self) -> bool {
        self.usb.starts_with('2') || self.usb.starts_with('1')
    }
}

/// The sentence when no RealSense camera is plugged in.
pub const NO_DEVICE: &str = "no RealSense camera found: plug a D405, D415 or D435 into a USB 3 port \
     (librealsense 2.56 no longer drives the SR300: see README, \"Cameras\")";

/// Picks the device to open among `devices` (as librealsense listed them).
///
/// # Errors
/// A sentence: no device at all, or no device with the serial number asked
/// for (naming those that are connected). Recordings are not chosen here.
pub fn choose(devices: &[DeviceInfo], want: &RealSenseDevice) -> Result<usize, String> {
    match want {
        RealSenseDevice::Recording(path) => Err(format!(
            "{} is a recording, not a connected device",
            path.display()
        )),
        _ if devices.is_empty() => Err(NO_DEVICE.to_owned()),
        RealSenseDevice::First => Ok(0),
        RealSenseDevice::Serial(serial) => devices
            .iter()
            .position(|d| &d.serial == serial)
            .ok_or_else(|| {
                let connected: Vec<String> = devices.iter().map(DeviceInfo::label).collect();
                format!(
                    "no RealSense camera with serial number {serial} is plugged in; connected: {}",
                    connected.join(", ")
                )
            }),
    }
}

/// A stream a device offers: kind ("colour"/"depth"), size, rate, format name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Offered {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Frames per second.
    pub fps: u32,
    /// The pixel format ("RGB8", "Z16").
    pub format: String,
}

/// The sentence when the device refuses the colour or depth stream asked for,
/// listing the sizes it offers in that format (and blaming a USB 2 link when
/// that is the reason).
pub fn stream_refused(
    device: &DeviceInfo,
    kind: &str,
    format: &str,
    settings: &RealSenseSettings,
    offered: &[Offered],
) -> String {
    let mut sizes: Vec<String> = offered
        .iter()
        .filter(|o| o.format == format)
        .map(|o| format!("{}×{}@{}", o.width, o.height, o.fps))
        .collect();
    sizes.sort();
    sizes.dedup();
    let usb = if device.on_usb2() {
        format!(
            " It is on a USB {} link, which limits the streams: use a USB 3 port and cable.",
            device.usb
        )
    } else {
        String::new()
    };
    let offers = if sizes.is_empty() {
        format!("it has no {kind} stream in {format}")
    } else {
        format!("it offers {format} at {}", sizes.join(", "))
    };
    format!(
        "the {} does not stream {kind} at {}×{} and {} fps in {format}: {offers}.{usb}",
        device.label(),
        settings.width,
        settings.height,
        settings.fps
    )
}

/// A note for a device on a USB 2 link (it may run, with dropped frames).
pub fn usb2_note(device: &DeviceInfo) -> Option<String> {
    device.on_usb2().then(|| {
        format!(
            "the {} is on a USB {} link: frames may drop; use a USB 3 port and cable",
            device.label(),
            device.usb
        )
    })
}

/// Checks a value for a sensor option against the range the sensor reports.
///
/// # Errors
/// A sentence naming the setting, the sensor and its range.
pub fn check_range(
    setting: &str,
    sensor: &str,
    value: f32,
    min: f32,
    max: f32,
) -> Result<(), String> {
    if value.is_finite() && value >= min && value <= max {
        Ok(())
    } else {
        Err(format!(
            "{setting} {value} is outside the {sensor}'s range {min}–{max}"
        ))
    }
}

/// Parses an exposure: `auto` or a positive number.
///
/// # Errors
/// A sentence saying what is accepted.
pub fn parse_exposure(s: &str) -> Result<Exposure, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(Exposure::Auto);
    }
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(Exposure::Manual(v)),
        _ => Err(format!(
            "{s:?} is not an exposure: give `auto` or a positive number in the sensor's units"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d435(serial: &str, usb: &str) -> DeviceInfo {
        DeviceInfo {
            name: "Intel RealSense D435".into(),
            serial: serial.into(),
            usb: usb.into(),
        }
    }

    #[test]
    fn a_device_is_chosen_by_serial_and_a_wrong_serial_names_those_connected() {
        let devices = [d435("111", "3.2"), d435("222", "3.2")];
        assert_eq!(choose(&devices, &RealSenseDevice::First), Ok(0));
        assert_eq!(
            choose(&devices, &RealSenseDevice::Serial("222".into())),
            Ok(1)
        );
        let err = choose(&devices, &RealSenseDevice::Serial("333".into())).unwrap_err();
        assert!(err.contains("serial number 333"), "{err}");
        assert!(
            err.contains("serial 111") && err.contains("serial 222"),
            "{err}"
        );
        let err = choose(&[], &RealSenseDevice::First).unwrap_err();
        assert!(err.starts_with("no RealSense camera found"), "{err}");
        assert!(err.contains("SR300"), "{err}");
    }

    #[test]
    fn a_refused_stream_lists_what_is_offered_and_blames_usb2() {
        let offered = [
            Offered {
                width: 640,
                height: 480,
                fps: 15,
                format: "RGB8".into(),
            },
            Offered {
                width: 424,
                height: 240,
                fps: 30,
                format: "RGB8".into(),
            },
            Offered {
                width: 640,
                height: 480,
                fps: 15,
                format: "YUYV".into(),
            },
        ];
        let s = RealSenseSettings::default();
        let text = stream_refused(&d435("9", "2.1"), "colour", "RGB8", &s, &offered);
        assert!(text.contains("640×480 and 30 fps"), "{text}");
        assert!(text.contains("424×240@30, 640×480@15"), "{text}");
        assert!(text.contains("USB 2.1 link"), "{text}");
        let text = stream_refused(&d435("9", "3.2"), "depth", "Z16", &s, &offered);
        assert!(text.contains("no depth stream in Z16"), "{text}");
        assert!(!text.contains("USB 3 port"), "{text}");
        assert!(usb2_note(&d435("9", "2.1")).is_some());
        assert!(usb2_note(&d435("9", "3.2")).is_none());
        assert!(usb2_note(&d435("9", "")).is_none());
    }

    #[test]
    fn settings_outside_the_range_and_bad_exposures_are_refused_in_words() {
        assert!(check_range("--exposure", "RGB Camera", 156.0, 1.0, 10000.0).is_ok());
        let err = check_range("--exposure", "RGB Camera", 20000.0, 1.0, 10000.0).unwrap_err();
        assert_eq!(
            err,
            "--exposure 20000 is outside the RGB Camera's range 1–10000"
        );
        assert_eq!(parse_exposure("auto"), Ok(Exposure::Auto));
        assert_eq!(parse_exposure("AUTO"), Ok(Exposure::Auto));
        assert_eq!(parse_exposure("166"), Ok(Exposure::Manual(166.0)));
        for bad in ["-3", "0", "fast", "NaN"] {
            assert!(parse_exposure(bad).unwrap_err().contains("auto"), "{bad}");
        }
    }
}
