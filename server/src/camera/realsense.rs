//! An Intel RealSense camera (D405, D415, D435, or any device librealsense
//! 2.56 drives) or a RealSense `.bag` recording, as a [`FrameSource`]: colour
//! (RGB8) with depth aligned to it by librealsense's `align` block, the
//! colour stream's intrinsics and the depth scale as the SDK reports them.
//!
//! Behind the cargo feature `realsense` (off by default): it links
//! librealsense2 through `realsense-rust` (README, "Cameras", says how to get
//! the SDK without root: `server/realsense/sdk.sh`). What needs no SDK —
//! choosing among the devices, the sentences for each way a camera fails to
//! start — is in [`super::realsense_settings`], tested in every build; this
//! module only talks to the SDK. Tests stream synthetic frames recorded by the
//! SDK's own recorder through its playback device (`tests/it/realsense.rs`).

use std::collections::HashSet;
use std::ffi::CString;
use std::path::Path;
use std::task::Poll;
use std::time::{Duration, SystemTime};

use image::{ImageBuffer, Luma, Rgb, RgbImage};
use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::device::Device;
use realsense_rust::frame::{ColorFrame, DepthFrame, FrameEx, PixelKind};
use realsense_rust::kind::{Rs2CameraInfo, Rs2Format, Rs2Option, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use realsense_rust::sensor::Sensor;

use super::realsense_settings::{
    self, DeviceInfo, Emitter, Exposure, Offered, RealSenseDevice, RealSenseSettings,
};
use super::{CameraError, DepthImage, Frame, FrameSource};
use crate::geometry::Intrinsics;

/// Frame sets dropped after the queue is emptied, so that a capture shows the
/// scene as it is when capture is called (the tablet may have just changed
/// what it draws), not a frame exposed before.
const SETTLE_FRAMES: usize = 2;

/// A recording that sends no frame set for this long has played to its end
/// (it plays at the recorded rate, a frame set every 33 ms at 30 fps): it is
/// started again from its first frame.
const END_OF_RECORDING: Duration = Duration::from_secs(1);

/// A streaming RealSense device or recording.
///
/// A recording is played once per pipeline and started again by its [`FrameSource::capture`]
/// when it has ended, rather than by librealsense's own repeat: its repeat
/// restarts the playback from a thread of its own, which races a pipeline being
/// stopped (seen as frames that never come and crashes in the SDK).
pub struct RealSense {
    /// `None` only while a recording is being started again.
    pipeline: Option<ActivePipeline>,
    /// Held for the pipeline's life, so the SDK starts once per camera.
    context: Context,
    label: String,
    note: Option<String>,
    settings: RealSenseSettings,
}

impl std::fmt::Debug for RealSense {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RealSense({})", self.label)
    }
}

fn device_error<E: std::fmt::Display>(what: &str) -> impl FnOnce(E) -> CameraError + '_ {
    move |e| CameraError::Device(format!("{what}: {e}"))
}

fn info(device: &Device, which: Rs2CameraInfo) -> String {
    device
        .info(which)
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn device_info(device: &Device) -> DeviceInfo {
    DeviceInfo {
        name: info(device, Rs2CameraInfo::Name),
        serial: info(device, Rs2CameraInfo::SerialNumber),
        usb: info(device, Rs2CameraInfo::UsbTypeDescriptor),
    }
}

fn format_name(format: Rs2Format) -> String {
    match format {
        Rs2Format::Rgb8 => "RGB8".into(),
        Rs2Format::Bgr8 => "BGR8".into(),
        Rs2Format::Rgba8 => "RGBA8".into(),
        Rs2Format::Bgra8 => "BGRA8".into(),
        Rs2Format::Yuyv => "YUYV".into(),
        Rs2Format::Z16 => "Z16".into(),
        other => format!("{other:?}").to_uppercase(),
    }
}

/// The video streams of `kind` that the device's sensors offer.
fn offered(device: &Device, kind: Rs2StreamKind) -> Vec<Offered> {
    device
        .sensors()
        .iter()
        .flat_map(Sensor::stream_profiles)
        .filter(|p| p.kind() == kind)
        .filter_map(|p| {
            let k = p.intrinsics().ok()?;
            Some(Offered {
                width: u32::try_from(k.width()).ok()?,
                height: u32::try_from(k.height()).ok()?,
                fps: u32::try_from(p.framerate()).ok()?,
                format: format_name(p.format()),
            })
        })
        .collect()
}

/// The sensor that streams `kind` (the colour stream's is the "RGB Camera"
/// on a D415/D435 and the "Stereo Module" on a D405).
fn sensor_of(device: &Device, kind: Rs2StreamKind) -> Option<Sensor> {
    device
        .sensors()
        .into_iter()
        .find(|s| s.stream_profiles().iter().any(|p| p.kind() == kind))
}

fn sensor_name(sensor: &Sensor) -> String {
    sensor
        .info(Rs2CameraInfo::Name)
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "sensor".into())
}

fn set_option(
    sensor: &mut Sensor,
    option: Rs2Option,
    value: f32,
    setting: &str,
    label: &str,
) -> Result<(), CameraError> {
    let name = sensor_name(sensor);
    if !sensor.supports_option(option) {
        return Err(CameraError::Device(format!(
            "the {label} has no {setting} on its {name}"
        )));
    }
    if let Some(range) = sensor.get_option_range(option) {
        realsense_settings::check_range(setting, &name, value, range.min, range.max)
            .map_err(CameraError::Device)?;
    }
    sensor.set_option(option, value).map_err(|e| {
        CameraError::Device(format!(
            "the {label}'s {name} refused {setting} {value}: {e}"
        ))
    })
}

fn apply_settings(
    device: &Device,
    settings: &RealSenseSettings,
    label: &str,
) -> Result<(), CameraError> {
    if let Some(mut colour) = sensor_of(device, Rs2StreamKind::Color) {
        match settings.exposure {
            Exposure::Auto => {
                if colour.supports_option(Rs2Option::EnableAutoExposure) {
                    set_option(
                        &mut colour,
                        Rs2Option::EnableAutoExposure,
                        1.0,
                        "auto-exposure",
                        label,
                    )?;
                }
            }
            Exposure::Manual(value) => {
                set_option(
                    &mut colour,
                    Rs2Option::EnableAutoExposure,
                    0.0,
                    "auto-exposure",
                    label,
                )?;
                set_option(&mut colour, Rs2Option::Exposure, value, "--exposure", label)?;
            }
        }
    }
    let on = match settings.emitter {
        Emitter::Unchanged => return Ok(()),
        Emitter::On => 1.0,
        Emitter::Off => 0.0,
    };
    match sensor_of(device, Rs2StreamKind::Depth) {
        Some(mut depth) if depth.supports_option(Rs2Option::EmitterEnabled) => set_option(
            &mut depth,
            Rs2Option::EmitterEnabled,
            on,
            "--emitter",
            label,
        ),
        _ => Err(CameraError::Device(format!(
            "the {label} has no IR emitter (a D405 has none): drop --emitter"
        ))),
    }
}

impl RealSense {
    /// Opens the device (or recording) that `settings` names and streams
    /// colour and depth; applies the exposure and emitter settings.
    ///
    /// # Errors
    /// [`CameraError::NotConnected`] when there is no such device;
    /// [`CameraError::Device`] in words when it refuses the streams (with the
    /// sizes it offers and, on a USB 2 link, that reason) or a setting; an
    /// unreadable recording as [`CameraError::Io`].
    pub fn open(settings: &RealSenseSettings) -> Result<Self, CameraError> {
        let context = Context::new().map_err(device_error("librealsense did not start"))?;
        let mut config = Config::new();
        let (width, height, fps) = (
            settings.width as usize,
            settings.height as usize,
            settings.fps as usize,
        );
        let wanted: Option<DeviceInfo> = match &settings.device {
            RealSenseDevice::Recording(path) => {
                std::fs::metadata(path).map_err(|source| CameraError::Io {
                    path: path.clone(),
                    source,
                })?;
                if settings.exposure != Exposure::Auto || settings.emitter != Emitter::Unchanged {
                    return Err(CameraError::Device(format!(
                        "{} is a recording: its exposure and emitter are as recorded (drop --exposure and --emitter)",
                        path.display()
                    )));
                }
                config = recording_config(path)?;
                None
            }
            want => {
                let devices = context.query_devices(HashSet::new());
                let infos: Vec<DeviceInfo> = devices.iter().map(device_info).collect();
                let i =
                    realsense_settings::choose(&infos, want).map_err(CameraError::NotConnected)?;
                let serial = CString::new(infos[i].serial.clone()).map_err(|_| {
                    CameraError::Device("the device's serial number has a NUL".into())
                })?;
                config
                    .enable_device_from_serial(&serial)
                    .map_err(device_error("selecting the device"))?;
                config
                    .enable_stream(
                        Rs2StreamKind::Depth,
                        None,
                        width,
                        height,
                        Rs2Format::Z16,
                        fps,
                    )
                    .map_err(device_error("depth stream"))?;
                config
                    .enable_stream(
                        Rs2StreamKind::Color,
                        None,
                        width,
                        height,
                        Rs2Format::Rgb8,
                        fps,
                    )
                    .map_err(device_error("colour stream"))?;
                let mut chosen = infos[i].clone();
                if infos.len() > 1 && want == &RealSenseDevice::First {
                    chosen.name = format!(
                        "{} (1 of {} plugged in: choose one with --camera realsense:SERIAL)",
                        chosen.name,
                        infos.len()
                    );
                }
                // Which stream is refused, in words, before the SDK's own message.
                let device = &devices[i];
                for (kind, name, format, sdk_format) in [
                    (Rs2StreamKind::Depth, "depth", "Z16", Rs2Format::Z16),
                    (Rs2StreamKind::Color, "colour", "RGB8", Rs2Format::Rgb8),
                ] {
                    let offers = offered(device, kind);
                    let fits = offers.iter().any(|o| {
                        o.format == format_name(sdk_format)
                            && (o.width, o.height, o.fps)
                                == (settings.width, settings.height, settings.fps)
                    });
                    if !fits {
                        return Err(CameraError::Device(realsense_settings::stream_refused(
                            &infos[i], name, format, settings, &offers,
                        )));
                    }
                }
                Some(chosen)
            }
        };
        let usb = wanted
            .as_ref()
            .and_then(realsense_settings::usb2_note)
            .map(|n| format!(" ({n})"))
            .unwrap_or_default();
        let pipeline = start(&context, config, &settings.device, &usb)?;
        let device = pipeline.profile().device();
        let (label, note) = match wanted {
            Some(info) => {
                let note = realsense_settings::usb2_note(&info);
                (info.label(), note)
            }
            None => {
                let info = device_info(device);
                let path = match &settings.device {
                    RealSenseDevice::Recording(p) => p.display().to_string(),
                    _ => String::new(),
                };
                (format!("recording {path} of {}", info.label()), None)
            }
        };
        if wanted_is_device(&settings.device) {
            apply_settings(device, settings, &label)?;
        }
        Ok(Self {
            pipeline: Some(pipeline),
            context,
            label,
            note,
            settings: settings.clone(),
        })
    }

    /// A note on how the device runs (a USB 2 link), if any.
    pub fn note(&self) -> Option<&str> {
        self.note.as_deref()
    }

    fn pipeline(&mut self) -> Result<&mut ActivePipeline, CameraError> {
        self.pipeline.as_mut().ok_or_else(|| {
            CameraError::Device(format!(
                "the {} did not start again after its last frame",
                self.label
            ))
        })
    }

    fn wait_within(
        &mut self,
        timeout: Duration,
    ) -> Result<realsense_rust::frame::CompositeFrame, CameraError> {
        let label = self.label.clone();
        self.pipeline()?.wait(Some(timeout)).map_err(|e| {
            CameraError::Device(format!(
                "no frames from the {label} within {:.1} s: {e}",
                timeout.as_secs_f64()
            ))
        })
    }

    fn wait(&mut self) -> Result<realsense_rust::frame::CompositeFrame, CameraError> {
        self.wait_within(self.settings.frame_timeout)
    }

    /// The next frame set of a recording: when it has played to its end, it
    /// is stopped and started again from its first frame.
    fn next_recorded(&mut self) -> Result<realsense_rust::frame::CompositeFrame, CameraError> {
        if let Ok(frames) = self.wait_within(END_OF_RECORDING) {
            return Ok(frames);
        }
        self.stop();
        if let RealSenseDevice::Recording(path) = &self.settings.device {
            let config = recording_config(path)?;
            self.pipeline = Some(start(&self.context, config, &self.settings.device, "")?);
        }
        self.wait()
    }

    /// Stops the streams before the pipeline goes: deleting a running
    /// pipeline leaves the SDK's threads delivering frames to it.
    fn stop(&mut self) {
        if let Some(pipeline) = self.pipeline.take() {
            drop(pipeline.stop());
        }
    }
}

impl Drop for RealSense {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A configuration that plays `path` once, colour and depth as recorded.
fn recording_config(path: &Path) -> Result<Config, CameraError> {
    let mut config = Config::new();
    config.enable_device_from_file(path, false).map_err(|e| {
        CameraError::Device(format!(
            "{}: not a RealSense recording: {e}",
            path.display()
        ))
    })?;
    config
        .enable_stream(Rs2StreamKind::Depth, None, 0, 0, Rs2Format::Z16, 0)
        .map_err(device_error("depth stream"))?;
    config
        .enable_stream(Rs2StreamKind::Color, None, 0, 0, Rs2Format::Any, 0)
        .map_err(device_error("colour stream"))?;
    Ok(config)
}

/// Starts a pipeline on `config`; a refusal in words (`usb`: a note on the
/// device's link, or empty).
fn start(
    context: &Context,
    config: Config,
    device: &RealSenseDevice,
    usb: &str,
) -> Result<ActivePipeline, CameraError> {
    let pipeline =
        InactivePipeline::try_from(context).map_err(device_error("librealsense pipeline"))?;
    pipeline.start(Some(config)).map_err(|e| match device {
        RealSenseDevice::Recording(path) => CameraError::Device(format!(
            "{} does not play as a RealSense recording with a colour and a depth stream: {e}",
            path.display()
        )),
        _ => CameraError::Device(format!("the streams did not start: {e}{usb}")),
    })
}

fn wanted_is_device(device: &RealSenseDevice) -> bool {
    !matches!(device, RealSenseDevice::Recording(_))
}

impl FrameSource for RealSense {
    fn describe(&self) -> String {
        format!(
            "RealSense {}, {}×{}, depth aligned to colour",
            self.label, self.settings.width, self.settings.height
        )
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        // Older frame sets waiting in the queue show the scene before this call.
        while let Ok(Poll::Ready(_)) = self.pipeline()?.poll() {}
        let frames = if wanted_is_device(&self.settings.device) {
            for _ in 0..SETTLE_FRAMES {
                self.wait()?;
            }
            self.wait()?
        } else {
            self.next_recorded()?
        };
        let captured_at = SystemTime::now();
        // Align is not Send: one per capture (it costs a table built once per frame).
        let mut align = Align::new(Rs2StreamKind::Color, 1)
            .map_err(device_error("librealsense align block"))?;
        align
            .queue(frames)
            .map_err(device_error("aligning depth to colour"))?;
        let aligned = align
            .wait(self.settings.frame_timeout)
            .map_err(device_error("aligning depth to colour"))?;
        let colour: Vec<ColorFrame> = aligned.frames_of_type();
        let depth: Vec<DepthFrame> = aligned.frames_of_type();
        let (Some(colour), Some(depth)) = (colour.first(), depth.first()) else {
            return Err(CameraError::Device(format!(
                "the {} sent a frame set without a colour or a depth frame",
                self.label
            )));
        };
        frame_from(colour, depth, captured_at)
    }
}

/// The frame of an aligned colour + depth pair.
fn frame_from(
    colour: &ColorFrame,
    depth: &DepthFrame,
    captured_at: SystemTime,
) -> Result<Frame, CameraError> {
    let k = colour
        .stream_profile()
        .intrinsics()
        .map_err(device_error("the colour stream's intrinsics"))?;
    let depth_scale_mm = f64::from(
        depth
            .depth_units()
            .map_err(device_error("the depth units"))?,
    ) * 1000.0;
    let too_big = |_| CameraError::Device("the colour frame is too large".into());
    let w = u32::try_from(colour.width()).map_err(too_big)?;
    let h = u32::try_from(colour.height()).map_err(too_big)?;
    let mut rgb = RgbImage::new(w, h);
    for (col, row, px) in rgb.enumerate_pixels_mut() {
        *px = match colour.get_unchecked(col as usize, row as usize) {
            PixelKind::Rgb8 { r, g, b } | PixelKind::Bgr8 { b, g, r } => Rgb([*r, *g, *b]),
            PixelKind::Rgba8 { r, g, b, .. } | PixelKind::Bgra8 { b, g, r, .. } => {
                Rgb([*r, *g, *b])
            }
            PixelKind::Yuyv { y, u, v } | PixelKind::Uyvy { y, u, v } => yuv_to_rgb(*y, *u, *v),
            other => {
                return Err(CameraError::Device(format!(
                    "the colour stream's format is not RGB, BGR or YUYV ({other:?})"
                )));
            }
        };
    }
    if (depth.width(), depth.height()) != (colour.width(), colour.height()) {
        return Err(CameraError::Device(format!(
            "the aligned depth is {}×{}, the colour {w}×{h}",
            depth.width(),
            depth.height()
        )));
    }
    let mut z: DepthImage = ImageBuffer::new(w, h);
    for (col, row, px) in z.enumerate_pixels_mut() {
        if let PixelKind::Z16 { depth } = depth.get_unchecked(col as usize, row as usize) {
            *px = Luma([*depth]);
        }
    }
    let frame = Frame {
        colour: rgb,
        depth: z,
        depth_scale_mm,
        intrinsics: Intrinsics {
            width: w,
            height: h,
            fx: f64::from(k.fx()),
            fy: f64::from(k.fy()),
            cx: f64::from(k.ppx()),
            cy: f64::from(k.ppy()),
        },
        captured_at,
    };
    frame.validate()?;
    Ok(frame)
}

/// BT.601 YUV (full range, as UVC cameras send YUYV) to RGB.
fn yuv_to_rgb(y: u8, u: u8, v: u8) -> Rgb<u8> {
    let (y, u, v) = (f32::from(y), f32::from(u) - 128.0, f32::from(v) - 128.0);
    let c = |x: f32| x.round().clamp(0.0, 255.0) as u8;
    Rgb([
        c(y + 1.402 * v),
        c(y - 0.344_136 * u - 0.714_136 * v),
        c(y + 1.772 * u),
    ])
}
