//! Service configuration: a TOML file, overridden by command-line flags, validated once at
//! start-up so that a wrong value stops the service with the key and the reason.

use crate::control::settings::GraspSettings;
use crate::perception::DetectorSet;
use crate::units::Milliamps;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The whole configuration. Every section and key is optional; unknown keys are errors, so a
/// typo never silently falls back to a default.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub server: ServerConfig,
    pub hardware: HardwareConfig,
    pub servo: ServoConfig,
    pub control: ControlConfig,
    /// Start-up values of the therapist's grasp settings (later changes are kept in the database).
    pub grasp: GraspSettings,
    pub safety: SafetyConfig,
    pub perception: PerceptionConfig,
    pub sim: SimConfig,
    pub gelsight: GelSightConfig,
    pub replay: ReplayConfig,
    pub recording: RecordingConfig,
    pub stream: StreamConfig,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// Address and port the HTTP server listens on.
    pub bind: SocketAddr,
    /// Folder for the database and recordings; created if missing.
    pub data_dir: PathBuf,
    /// Database file; relative paths are inside `data_dir`.
    pub database: PathBuf,
    /// Folder of the dashboard's static files (JS, CSS).
    pub static_dir: PathBuf,
    /// There is no login yet: binding to a non-loopback address needs this explicit opt-in.
    pub allow_unauthenticated_lan: bool,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("data"),
            database: PathBuf::from("sixthfinger.db"),
            static_dir: PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/web/static")),
            allow_unauthenticated_lan: false,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensorKind {
    /// The built-in gel simulator driven by the finger/object physics.
    #[default]
    Sim,
    /// A GelSight Mini over USB (build with `--features gelsight`), see `[gelsight]`.
    Gelsight,
    /// A recording played back as the sensor, see `[replay]`.
    Replay,
}

impl std::str::FromStr for SensorKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sim" => Ok(SensorKind::Sim),
            "gelsight" => Ok(SensorKind::Gelsight),
            "replay" => Ok(SensorKind::Replay),
            other => Err(format!("unknown sensor \"{other}\": use sim, gelsight or replay")),
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ServoKind {
    /// A virtual MX-64 on a pseudo-terminal, on the simulator's physics, driven by the real driver.
    #[default]
    Sim,
    /// A Dynamixel MX-64(2.0) on the serial port named in `[servo]`.
    Mx64,
}

/// The servo on the bus and the finger's tendon range.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
    /// Serial port of the U2D2 (ignored by the simulator, which makes its own).
    pub port: String,
    /// Must match the servo's Baud Rate register (57600 from the factory).
    pub baud: u32,
    pub id: u8,
    /// Goal/Present Position of the open finger, ticks.
    pub open_position: i64,
    /// Goal/Present Position of the fully closed finger (end of tendon travel), ticks.
    pub closed_position: i64,
    /// Profile Velocity of moves, 0.229 rpm per unit (0 = unlimited).
    pub profile_velocity: u32,
    /// Profile Acceleration of moves, 214.577 rev/min² per unit (0 = unlimited).
    pub profile_acceleration: u32,
}

impl Default for ServoConfig {
    fn default() -> Self {
        let range = crate::servo::mx64::TendonRange::default();
        ServoConfig {
            port: "/dev/ttyUSB0".into(),
            baud: 1_000_000,
            id: 1,
            open_position: range.open,
            closed_position: range.closed,
            profile_velocity: 0,
            profile_acceleration: 0,
        }
    }
}

impl ServoConfig {
    pub fn range(&self) -> crate::servo::mx64::TendonRange {
        crate::servo::mx64::TendonRange { open: self.open_position, closed: self.closed_position }
    }
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardwareConfig {
    pub sensor: SensorKind,
    pub servo: ServoKind,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Control tick period.
    pub tick_ms: u32,
    /// Closing without touch for this long ends the grasp ("no object").
    pub closing_timeout_ms: u32,
    /// After touch, time at the initial grip current before slip watch starts.
    pub settle_ms: u32,
    /// Opening that takes longer than this raises a fault.
    pub release_timeout_ms: u32,
    /// Touch lost for this long while holding ends the grasp as "contact lost".
    pub contact_lost_ms: u32,
    /// No new tactile frame for this long is a sensor loss.
    pub sensor_timeout_ms: u32,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            tick_ms: 10,
            closing_timeout_ms: 4000,
            settle_ms: 200,
            release_timeout_ms: 3000,
            contact_lost_ms: 300,
            sensor_timeout_ms: 500,
        }
    }
}

/// Which touch and slip detectors the service runs, and where their models are.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    /// "auto", or a detector set: "baseline", "model", "timesformer", "fused" (see
    /// [`DetectorChoice`]).
    pub detector: DetectorChoice,
    /// Folder of touch.onnx, slip.onnx and slip_timesformer.onnx (with its .json). A relative
    /// path is resolved against the working directory of the process; an installation names an
    /// absolute one. A missing model falls back to its baseline, with a warning.
    pub models_dir: PathBuf,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        PerceptionConfig { detector: DetectorChoice::Auto, models_dir: PathBuf::from("models") }
    }
}

/// `perception.detector`: a [`DetectorSet`] by name, or "auto".
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DetectorChoice {
    /// The baselines with the simulated sensor, `fused` with a GelSight Mini or a replayed
    /// recording: the models were trained on real GelSight frames, not on the simulator's
    /// renderings, and the simulated closed-loop tests are tuned to the baselines. Of the
    /// learned sets, `fused` had the best cross-validated balanced accuracy and the fewest false
    /// alarms (models/MODEL_CARD.md), at 4–7 ms per frame.
    #[default]
    Auto,
    Fixed(DetectorSet),
}

impl DetectorChoice {
    /// The detector set for `sensor`.
    pub fn resolve(self, sensor: SensorKind) -> DetectorSet {
        match (self, sensor) {
            (DetectorChoice::Fixed(set), _) => set,
            (DetectorChoice::Auto, SensorKind::Sim) => DetectorSet::Baseline,
            (DetectorChoice::Auto, SensorKind::Gelsight | SensorKind::Replay) => DetectorSet::Fused,
        }
    }
}

impl TryFrom<String> for DetectorChoice {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        if s == "auto" {
            return Ok(DetectorChoice::Auto);
        }
        s.parse().map(DetectorChoice::Fixed).map_err(|_| {
            format!("unknown detector \"{s}\": use auto, {}", crate::perception::detector_set::NAMES.join(", "))
        })
    }
}

impl From<DetectorChoice> for String {
    fn from(c: DetectorChoice) -> String {
        match c {
            DetectorChoice::Auto => "auto".into(),
            DetectorChoice::Fixed(set) => set.name().into(),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Absolute ceiling for any grip current setting of this installation.
    pub hard_max_current_ma: Milliamps,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig { hard_max_current_ma: Milliamps(2000) }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Mass of the simulated object.
    pub object_mass_g: f64,
    /// Static friction coefficient between gel and object.
    pub friction: f64,
    /// Seed of the sensor noise, so simulated runs repeat.
    pub seed: u64,
    /// Simulated camera frame rate.
    pub fps: f64,
    /// Shape of the simulated object where it touches the gel: sphere, cylinder, box, textured.
    pub indenter: crate::sim::gel::Indenter,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GelSightConfig {
    /// Which camera: "auto" (the first GelSight Mini, by USB id 0c45:636d or name), a piece of
    /// its V4L2 name (e.g. the serial "28DJ-3ENE"), a USB id "vvvv:pppp", or a /dev path.
    pub device: String,
    /// No frame for this long counts as a lost sensor (the camera delivers every 40–55 ms).
    pub stall_ms: u32,
    /// Manual exposure (V4L2 exposure_absolute, 100 µs units) with auto exposure off.
    pub exposure: i64,
    /// Manual white balance temperature, kelvin, with auto white balance off.
    pub white_balance_k: i64,
    /// First wait before reopening a lost camera; it doubles up to `reconnect_max_ms`.
    pub reconnect_first_ms: u32,
    pub reconnect_max_ms: u32,
}

impl Default for GelSightConfig {
    fn default() -> Self {
        GelSightConfig {
            device: "auto".into(),
            stall_ms: 100,
            exposure: 180,
            white_balance_k: 4500,
            reconnect_first_ms: 20,
            reconnect_max_ms: 1000,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// The recording folder to play (see docs/recordings.md).
    pub path: PathBuf,
    /// Play at the recorded speed (true) or as fast as the controller polls (false).
    pub real_time: bool,
    /// Start again at the end instead of reporting the sensor lost.
    #[serde(rename = "loop")]
    pub looping: bool,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig { path: PathBuf::new(), real_time: true, looping: true }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingConfig {
    /// Record every grasp's tactile frames and telemetry.
    pub enabled: bool,
    /// Folder of the recordings; relative paths are inside `server.data_dir`.
    pub dir: PathBuf,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        RecordingConfig { enabled: true, dir: PathBuf::from("recordings") }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig { object_mass_g: 200.0, friction: 0.6, seed: 1, fps: 25.0, indenter: Default::default() }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StreamConfig {
    /// JPEG quality of the frames sent to viewers (1–100).
    pub jpeg_quality: u8,
    /// Telemetry messages per second sent to each viewer.
    pub telemetry_hz: u32,
    /// A viewer that takes no data for this long is disconnected.
    pub viewer_timeout_ms: u32,
}

impl Default for StreamConfig {
    fn default() -> Self {
        StreamConfig { jpeg_quality: 80, telemetry_hz: 25, viewer_timeout_ms: 10_000 }
    }
}

/// A configuration problem, naming the file, the key and what to do.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config file {path} is not valid: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config key `{key}` = {value}: {reason}")]
    Invalid { key: String, value: String, reason: String },
}

fn invalid(key: &str, value: impl std::fmt::Display, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { key: key.to_string(), value: value.to_string(), reason: reason.into() }
}

impl Config {
    /// Reads `path` (TOML). Nothing is validated yet: flags may still override values.
    pub fn from_file(path: &Path) -> Result<Config, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        Config::from_toml(&text).map_err(|message| ConfigError::Parse { path: path.to_path_buf(), message })
    }

    /// Parses TOML text; the error message names the line and key.
    pub fn from_toml(text: &str) -> Result<Config, String> {
        toml::from_str(text).map_err(|e| e.to_string().trim_end().to_string())
    }

    /// The recordings folder, resolved against the data dir.
    pub fn recordings_path(&self) -> PathBuf {
        self.server.data_dir.join(&self.recording.dir)
    }

    /// The detector set the service runs: `perception.detector`, with "auto" resolved for the sensor.
    pub fn detectors(&self) -> DetectorSet {
        self.perception.detector.resolve(self.hardware.sensor)
    }

    /// The database file, resolved against the data dir.
    pub fn database_path(&self) -> PathBuf {
        self.server.data_dir.join(&self.server.database)
    }

    /// Checks every value that has a valid range; the first bad key is reported.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.server;
        if !s.bind.ip().is_loopback() && !s.allow_unauthenticated_lan {
            return Err(invalid(
                "server.bind",
                s.bind,
                "binding to a non-loopback address would open grasp control to the network without a login; \
                 bind 127.0.0.1, or set server.allow_unauthenticated_lan = true on a closed clinic network",
            ));
        }
        if s.data_dir.as_os_str().is_empty() {
            return Err(invalid("server.data_dir", "\"\"", "must name a folder (it is created if missing)"));
        }
        if !s.static_dir.join("app.js").is_file() {
            return Err(invalid(
                "server.static_dir",
                s.static_dir.display(),
                "does not hold the dashboard's app.js; point it at the repository's web/static folder",
            ));
        }
        let sv = &self.servo;
        if sv.id > 252 {
            return Err(invalid("servo.id", sv.id, "must be between 0 and 252"));
        }
        if crate::servo::mx64::BAUD_RATES.iter().all(|b| *b != sv.baud) {
            return Err(invalid(
                "servo.baud",
                sv.baud,
                format!("must be one the MX-64 supports: {:?}", crate::servo::mx64::BAUD_RATES),
            ));
        }
        let span = sv.closed_position - sv.open_position;
        if span.abs() < 256 || sv.open_position.abs() > 1_048_575 || sv.closed_position.abs() > 1_048_575 {
            return Err(invalid(
                "servo.closed_position",
                sv.closed_position,
                "open and closed positions must lie within ±1048575 ticks and at least 256 ticks apart",
            ));
        }
        if sv.profile_velocity > 32767 {
            return Err(invalid("servo.profile_velocity", sv.profile_velocity, "must be between 0 and 32767"));
        }
        if sv.profile_acceleration > 32767 {
            return Err(invalid("servo.profile_acceleration", sv.profile_acceleration, "must be between 0 and 32767"));
        }
        if self.hardware.servo == ServoKind::Mx64 && sv.port.trim().is_empty() {
            return Err(invalid(
                "servo.port",
                "\"\"",
                "name the U2D2's serial port, e.g. /dev/ttyUSB0 (see `sixthfinger devices`)",
            ));
        }
        let c = &self.control;
        let range = |key: &str, v: u32, lo: u32, hi: u32| {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(invalid(key, v, format!("must be between {lo} and {hi}")))
            }
        };
        range("control.tick_ms", c.tick_ms, 1, 100)?;
        range("control.closing_timeout_ms", c.closing_timeout_ms, 100, 60_000)?;
        range("control.settle_ms", c.settle_ms, 0, 5_000)?;
        range("control.release_timeout_ms", c.release_timeout_ms, 100, 60_000)?;
        range("control.contact_lost_ms", c.contact_lost_ms, c.tick_ms, 10_000)?;
        range("control.sensor_timeout_ms", c.sensor_timeout_ms, 2 * c.tick_ms, 10_000)?;
        let hard = self.safety.hard_max_current_ma;
        // 6.5 A is the MX-64's own current limit (1941 × 3.36 mA).
        if hard.0 <= 0 || hard.0 > 6_500 {
            return Err(invalid("safety.hard_max_current_ma", hard.0, "must be between 1 and 6500 mA"));
        }
        self.grasp
            .validate(hard)
            .map_err(|e| invalid(&format!("grasp.{}", e.field), field_value(&self.grasp, &e.field), e.reason))?;
        let sim = &self.sim;
        if !(sim.object_mass_g > 0.0 && sim.object_mass_g <= 5_000.0) {
            return Err(invalid("sim.object_mass_g", sim.object_mass_g, "must be between 0 and 5000 g"));
        }
        if !(sim.friction > 0.05 && sim.friction <= 2.0) {
            return Err(invalid("sim.friction", sim.friction, "must be between 0.05 and 2"));
        }
        if !(sim.fps >= 1.0 && sim.fps <= 120.0) {
            return Err(invalid("sim.fps", sim.fps, "must be between 1 and 120"));
        }
        let g = &self.gelsight;
        range("gelsight.stall_ms", g.stall_ms, 20, 10_000)?;
        range("gelsight.reconnect_first_ms", g.reconnect_first_ms, 1, 10_000)?;
        range("gelsight.reconnect_max_ms", g.reconnect_max_ms, g.reconnect_first_ms, 60_000)?;
        if !(2_000..=10_000).contains(&g.white_balance_k) {
            return Err(invalid("gelsight.white_balance_k", g.white_balance_k, "must be between 2000 and 10000 K"));
        }
        if !(1..=10_000).contains(&g.exposure) {
            return Err(invalid("gelsight.exposure", g.exposure, "must be between 1 and 10000"));
        }
        if self.hardware.sensor == SensorKind::Replay && !self.replay.path.join("meta.json").is_file() {
            return Err(invalid(
                "replay.path",
                format!("\"{}\"", self.replay.path.display()),
                "must name a recording folder (one with meta.json), e.g. data/recordings/grasp-000001",
            ));
        }
        if self.hardware.sensor == SensorKind::Gelsight && !cfg!(feature = "gelsight") {
            return Err(invalid(
                "hardware.sensor",
                "\"gelsight\"",
                "this build has no GelSight capture: build with `cargo build --release --features gelsight` \
                 (needs libclang; see README)",
            ));
        }
        if self.perception.models_dir.as_os_str().is_empty() {
            return Err(invalid(
                "perception.models_dir",
                "\"\"",
                "must name the folder of the model files, e.g. \"models\" or \"/usr/local/share/sixthfinger/models\"",
            ));
        }
        if !(1..=100).contains(&self.stream.jpeg_quality) {
            return Err(invalid("stream.jpeg_quality", self.stream.jpeg_quality, "must be between 1 and 100"));
        }
        range("stream.telemetry_hz", self.stream.telemetry_hz, 1, 100)?;
        range("stream.viewer_timeout_ms", self.stream.viewer_timeout_ms, 100, 600_000)?;
        Ok(())
    }
}

fn field_value(settings: &GraspSettings, field: &str) -> String {
    serde_json::to_value(settings).ok().and_then(|v| v.get(field).map(|x| x.to_string())).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate() {
        Config::default().validate().unwrap();
    }

    #[test]
    fn unknown_key_is_named() {
        let e = Config::from_toml("[control]\ntick_msec = 5\n").unwrap_err();
        assert!(e.contains("tick_msec"), "{e}");
    }

    #[test]
    fn out_of_range_value_names_key_and_reason() {
        let c = Config::from_toml("[control]\ntick_ms = 0\n").unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("control.tick_ms") && e.contains("between 1 and 100"), "{e}");
    }

    #[test]
    fn grasp_defaults_above_hard_cap_are_refused() {
        let c = Config::from_toml("[grasp]\nmax_current_ma = 3000\n").unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("grasp.max_current_ma") && e.contains("3000"), "{e}");
    }

    #[test]
    fn lan_bind_needs_opt_in() {
        let c = Config::from_toml("[server]\nbind = \"0.0.0.0:8080\"\n").unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("server.bind"));
        let c = Config::from_toml("[server]\nbind = \"0.0.0.0:8080\"\nallow_unauthenticated_lan = true\n").unwrap();
        c.validate().unwrap();
    }

    #[test]
    fn the_example_config_is_valid_and_says_the_defaults() {
        let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/sixthfinger.example.toml"));
        let c = Config::from_file(path).unwrap();
        c.validate().unwrap();
        assert_eq!(toml::to_string(&c).unwrap(), toml::to_string(&Config::default()).unwrap());
    }

    #[test]
    fn the_detector_is_one_of_the_named_choices_and_auto_follows_the_sensor() {
        let e = Config::from_toml("[perception]\ndetector = \"gru\"\n").unwrap_err();
        assert!(e.contains("detector") && e.contains("use auto, baseline, model, timesformer, fused"), "{e}");
        let c = Config::from_toml("[perception]\ndetector = \"timesformer\"\n").unwrap();
        assert_eq!(c.detectors(), DetectorSet::Timesformer);
        let mut c = Config::default();
        assert_eq!(c.detectors(), DetectorSet::Baseline, "the simulator runs the baselines");
        for sensor in [SensorKind::Gelsight, SensorKind::Replay] {
            c.hardware.sensor = sensor;
            assert_eq!(c.detectors(), DetectorSet::Fused, "{sensor:?} runs the models");
        }
        let c = Config::from_toml("[perception]\nmodels_dir = \"\"\n").unwrap();
        assert!(c.validate().unwrap_err().to_string().contains("perception.models_dir"));
    }

    #[test]
    fn wrong_type_is_a_parse_error() {
        let e = Config::from_toml("[sim]\nfriction = \"high\"\n").unwrap_err();
        assert!(e.contains("friction"), "{e}");
    }
}
