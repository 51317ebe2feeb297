//! The GelSight Mini over V4L2 (nokhwa), cargo feature `gelsight`.
//!
//! Opens the camera found by name or USB id (`sensor::discovery`), asks for its one mode (MJPEG
//! 3280×2464 at 25 fps), switches auto exposure and auto white balance off where the camera
//! offers the controls, and hands the raw MJPEG of each frame to the reduced-scale decoder
//! (`sensor::decode`). Frames are stamped when the driver hands them over, before decoding. A
//! failing read closes the device; [`CaptureSource`] reopens it with back-off.

use super::Config;
use crate::sensor::capture::{Backoff, Camera, CameraError, CaptureSource, Captured};
use crate::sensor::decode::decode_frame;
use crate::sensor::discovery::{find_sensor, video_devices_in, Selector};
use crate::sensor::{FRAME_HEIGHT, FRAME_WIDTH};
use nokhwa::pixel_format::RgbFormat;
use nokhwa::utils::{
    CameraFormat, CameraIndex, ControlValueSetter, FrameFormat, KnownCameraControl, RequestedFormat,
    RequestedFormatType, Resolution,
};
use std::path::Path;
use std::time::{Duration, Instant};

/// V4L2 control ids the UVC driver uses for the camera's auto modes (linux/v4l2-controls.h).
const V4L2_CID_EXPOSURE_AUTO: u128 = 0x009a_0901;
const V4L2_CID_EXPOSURE_ABSOLUTE: u128 = 0x009a_0902;
const V4L2_CID_AUTO_WHITE_BALANCE: u128 = 0x0098_090c;
const V4L2_CID_WHITE_BALANCE_TEMPERATURE: u128 = 0x0098_091a;
/// `V4L2_EXPOSURE_MANUAL` of the exposure_auto menu.
const EXPOSURE_MANUAL: i64 = 1;

/// Undecodable frames in a row that are skipped before the stream counts as broken.
const MAX_BAD_FRAMES: u32 = 4;

pub struct GelSightCamera {
    config: Config,
    camera: Option<nokhwa::Camera>,
}

/// The GelSight Mini as the control thread sees it: captured on its own thread, reconnecting.
pub fn source(config: &Config) -> CaptureSource {
    let backoff = Backoff {
        first: Duration::from_millis(config.reconnect_first_ms as u64),
        max: Duration::from_millis(config.reconnect_max_ms as u64),
    };
    let stall = Some(Duration::from_millis(config.stall_ms as u64));
    let config = config.clone();
    CaptureSource::spawn("gelsight", move || GelSightCamera { config, camera: None }, backoff, stall)
}

impl GelSightCamera {
    fn set_controls(&self, camera: &mut nokhwa::Camera) {
        let c = &self.config;
        let controls = [
            ("exposure_auto (manual)", V4L2_CID_EXPOSURE_AUTO, ControlValueSetter::Integer(EXPOSURE_MANUAL)),
            ("exposure_absolute", V4L2_CID_EXPOSURE_ABSOLUTE, ControlValueSetter::Integer(c.exposure)),
            ("white_balance_automatic (off)", V4L2_CID_AUTO_WHITE_BALANCE, ControlValueSetter::Boolean(false)),
            (
                "white_balance_temperature",
                V4L2_CID_WHITE_BALANCE_TEMPERATURE,
                ControlValueSetter::Integer(c.white_balance_k),
            ),
        ];
        for (name, id, value) in controls {
            // Cameras differ in what they expose; a missing control is worth a line, not a failure.
            if let Err(e) = camera.set_camera_control(KnownCameraControl::Other(id), value) {
                tracing::warn!("GelSight: cannot set {name}: {e}; lighting may drift");
            }
        }
    }
}

impl Camera for GelSightCamera {
    fn open(&mut self) -> Result<String, CameraError> {
        let devices = video_devices_in(Path::new("/sys/class/video4linux"));
        let device = find_sensor(&devices, &Selector::parse(&self.config.device)).map_err(CameraError::NotFound)?;
        let n: u32 = device
            .path
            .to_string_lossy()
            .trim_start_matches("/dev/video")
            .parse()
            .map_err(|_| CameraError::NotAVideoNode(device.path.clone()))?;
        let mode = CameraFormat::new(Resolution::new(3280, 2464), FrameFormat::MJPEG, 25);
        let format = RequestedFormat::new::<RgbFormat>(RequestedFormatType::Closest(mode));
        let failed = |step: &'static str| {
            let (device, name) = (device.path.clone(), device.name.clone());
            move |e: nokhwa::NokhwaError| CameraError::Open { step, device, name, why: e.to_string() }
        };
        let mut camera = nokhwa::Camera::new(CameraIndex::Index(n), format).map_err(failed("open"))?;
        self.set_controls(&mut camera);
        camera.open_stream().map_err(failed("start streaming from"))?;
        let f = camera.camera_format();
        let found = format!(
            "{} \"{}\" {}×{} {:?} @ {} fps",
            device.path.display(),
            device.name,
            f.width(),
            f.height(),
            f.format(),
            f.frame_rate()
        );
        self.camera = Some(camera);
        Ok(found)
    }

    fn grab(&mut self) -> Result<Captured, CameraError> {
        let camera = self.camera.as_mut().ok_or(CameraError::NotOpen)?;
        let mut rgb = vec![0u8; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
        // A torn USB transfer gives one broken JPEG: skip it. Several in a row mean the stream is
        // broken, and the capture thread reopens it.
        let mut bad = 0;
        loop {
            let jpeg = camera.frame_raw().map_err(|e| CameraError::Read(e.to_string()))?;
            let captured = Instant::now();
            match decode_frame(&jpeg, &mut rgb) {
                Ok(()) => return Ok(Captured { captured, width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb, truth: None }),
                Err(e) if bad < MAX_BAD_FRAMES => {
                    bad += 1;
                    tracing::warn!("GelSight: skipping a bad frame: {e}");
                }
                Err(e) => return Err(CameraError::BadFrames { count: MAX_BAD_FRAMES, last: e.to_string() }),
            }
        }
    }

    fn close(&mut self) {
        if let Some(mut c) = self.camera.take() {
            let _ = c.stop_stream();
        }
    }
}
