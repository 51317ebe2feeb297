//! Service configuration: a TOML file, overridden by command-line flags, validated once at
//! start-up so that a wrong value stops the service with the key and the reason. Each section
//! is a type of the module that uses it, which validates it; this file only composes them.

use crate::api::stream;
use crate::auth;
use crate::control::{self, safety, trial_recording};
use crate::domain::settings::GraspSettings;
use crate::perception::{self, DetectorSet};
use crate::sensor::{gelsight, replay};
use crate::servo;
use crate::sim;
use crate::store;
use crate::validate::Invalid;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The whole configuration. Every section and key is optional; unknown keys are errors, so a
/// typo never silently falls back to a default.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub server: ServerConfig,
    pub http: crate::http::Config,
    pub auth: auth::Config,
    pub hardware: HardwareConfig,
    pub servo: servo::Config,
    pub control: control::Config,
    /// Start-up values of the therapist's grasp settings (later changes are kept in the database).
    pub grasp: GraspSettings,
    pub safety: safety::Config,
    pub perception: perception::Config,
    pub sim: sim::Config,
    pub gelsight: gelsight::Config,
    pub replay: replay::Config,
    pub recording: trial_recording::Config,
    pub stream: stream::Config,
    pub store: store::text::Config,
    /// The patient's button (`crate::trigger`).
    pub trigger: crate::trigger::Config,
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
    /// The TLS certificate chain (PEM) and its private key (PEM): with both, the service speaks
    /// HTTPS only. A bind that is not loopback needs them (`sixthfinger cert self-signed`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_cert: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_key: Option<PathBuf>,
    /// Gone: sign-ins are always required, and a LAN bind needs TLS. Kept only to say so.
    #[serde(skip_serializing)]
    pub allow_unauthenticated_lan: Option<bool>,
    /// Names and addresses browsers use to reach the service, besides localhost, the loopback
    /// addresses and the bind address; a request naming another host is refused.
    pub hosts: Vec<String>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("data"),
            database: PathBuf::from("sixthfinger.db"),
            static_dir: PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/web/static")),
            tls_cert: None,
            tls_key: None,
            allow_unauthenticated_lan: None,
            hosts: Vec::new(),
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

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardwareConfig {
    pub sensor: SensorKind,
    pub servo: ServoKind,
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

impl From<Invalid> for ConfigError {
    fn from(e: Invalid) -> ConfigError {
        ConfigError::Invalid { key: e.key, value: e.value, reason: e.reason }
    }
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
        self.perception.detector.resolve(self.real_gel())
    }

    /// The database file, resolved against the data dir.
    pub fn database_path(&self) -> PathBuf {
        self.server.data_dir.join(&self.server.database)
    }

    /// Whether the tactile images are real gel (a GelSight Mini or a recording of one).
    pub fn real_gel(&self) -> bool {
        self.hardware.sensor != SensorKind::Sim
    }

    /// Checks every value that has a valid range; the first bad key is reported.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.server;
        if s.allow_unauthenticated_lan.is_some() {
            return Err(invalid(
                "server.allow_unauthenticated_lan",
                s.allow_unauthenticated_lan.unwrap_or_default(),
                "is gone: everybody signs in now, and a LAN bind needs TLS (server.tls_cert and server.tls_key, \
                 e.g. from `sixthfinger cert self-signed`); remove the line",
            ));
        }
        match (&s.tls_cert, &s.tls_key) {
            (Some(_), None) => {
                return Err(invalid("server.tls_key", "(missing)", "tls_cert needs its private key, tls_key"))
            }
            (None, Some(_)) => {
                return Err(invalid("server.tls_cert", "(missing)", "tls_key needs its certificate, tls_cert"))
            }
            _ => {}
        }
        for (key, path) in [("server.tls_cert", &s.tls_cert), ("server.tls_key", &s.tls_key)] {
            if let Some(p) = path.as_ref().filter(|p| !p.is_file()) {
                return Err(invalid(
                    key,
                    p.display(),
                    "no such file: write a certificate with `sixthfinger cert self-signed --host NAME`",
                ));
            }
        }
        if !s.bind.ip().is_loopback() && s.tls_cert.is_none() {
            return Err(invalid(
                "server.bind",
                s.bind,
                "a bind other than loopback needs TLS, so that passwords and patient data do not cross the \
                 network in clear: set server.tls_cert and server.tls_key (`sixthfinger cert self-signed --host \
                 NAME` writes them), or bind 127.0.0.1",
            ));
        }
        if let Some(bad) = s.hosts.iter().find(|h| h.is_empty() || h.contains(['/', ' ', '\t']) || h.contains("://")) {
            return Err(invalid(
                "server.hosts",
                format!("{bad:?}"),
                "each entry is a host name or address as a browser's address bar shows it, without scheme or \
                 path, e.g. \"finger-1.clinic.lan\" or \"192.168.1.20\"",
            ));
        }
        if s.bind.ip().is_unspecified() && s.hosts.is_empty() {
            return Err(invalid(
                "server.hosts",
                "[]",
                format!(
                    "bind {} serves every address of this machine: name the ones browsers use, e.g. \
                     hosts = [\"192.168.1.20\", \"finger-1.clinic.lan\"]",
                    s.bind
                ),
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
        let section = |name: &str, r: Result<(), Invalid>| r.map_err(|e| ConfigError::from(e.within(name)));
        section("http", self.http.validate())?;
        section("auth", self.auth.validate())?;
        section("servo", self.servo.validate(self.hardware.servo == ServoKind::Mx64))?;
        section("control", self.control.validate())?;
        section("safety", self.safety.validate())?;
        let hard = self.safety.hard_max_current_ma;
        self.grasp
            .validate(hard)
            .map_err(|e| invalid(&format!("grasp.{}", e.field), field_value(&self.grasp, &e.field), e.reason))?;
        section("sim", self.sim.validate())?;
        section("gelsight", self.gelsight.validate())?;
        if self.hardware.sensor == SensorKind::Replay {
            section("replay", self.replay.validate())?;
        }
        if self.hardware.sensor == SensorKind::Gelsight && !cfg!(feature = "gelsight") {
            return Err(invalid(
                "hardware.sensor",
                "\"gelsight\"",
                "this build has no GelSight capture: build with `cargo build --release --features gelsight` \
                 (needs libclang; see README)",
            ));
        }
        section("perception", self.perception.validate())?;
        section("recording", self.recording.validate())?;
        section("stream", self.stream.validate())?;
        section("store", self.store.validate())?;
        section("trigger", self.trigger.validate())?;
        if self.hardware.servo == ServoKind::Mx64 && self.trigger.replay.is_none() {
            section("trigger", self.trigger.validate_named())?;
        }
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
    fn a_lan_bind_needs_tls_and_its_names() {
        let c = Config::from_toml("[server]\nbind = \"0.0.0.0:8080\"\n").unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("server.bind") && e.contains("TLS"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        for f in ["cert.pem", "key.pem"] {
            std::fs::write(dir.path().join(f), "x").unwrap();
        }
        let tls = format!(
            "tls_cert = {:?}\ntls_key = {:?}\n",
            dir.path().join("cert.pem").display().to_string(),
            dir.path().join("key.pem").display().to_string()
        );
        let c = Config::from_toml(&format!("[server]\nbind = \"0.0.0.0:8080\"\n{tls}")).unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("server.hosts") && e.contains("every address"), "{e}");
        let lan = format!("[server]\nbind = \"0.0.0.0:8080\"\nhosts = [\"192.168.1.20\"]\n{tls}");
        Config::from_toml(&lan).unwrap().validate().unwrap();
        let half = "[server]\ntls_cert = \"/etc/ssl/cert.pem\"\n";
        assert!(Config::from_toml(half).unwrap().validate().unwrap_err().to_string().contains("server.tls_key"));
        let gone = "[server]\nallow_unauthenticated_lan = true\n";
        let e = Config::from_toml(gone).unwrap().validate().unwrap_err().to_string();
        assert!(e.contains("is gone") && e.contains("tls_cert"), "{e}");
        let url = "[server]\nhosts = [\"http://finger.lan\"]\n";
        assert!(Config::from_toml(url).unwrap().validate().unwrap_err().to_string().contains("without scheme"));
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
