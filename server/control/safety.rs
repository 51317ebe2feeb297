//! The control thread's safety rules, as pure functions of what happened and when: no I/O, no
//! clock of their own, so each rule is unit-tested with made-up times as `grasp.rs` is.
//!
//! | rule | input | action |
//! |---|---|---|
//! | force ceiling | `[safety] hard_max_current_ma` | no setting, and so no goal current, above it |
//! | servo read failures | status reads that fail, and since when | line noise until they have failed for half a tick period; then a fault |
//! | hardware alert | the servo's alert bit, edge | a fault with torque off (the servo has dropped it) |
//! | fault action | the kind of servo failure | torque off for a hardware error; otherwise keep the goals and ask to check power and cable |
//! | sensor loss | no frame for `sensor_timeout_ms`, or a source error | one alarm; a grasp in progress freezes with its grip held until frames return |
//! | e-stop | a command on its own path | torque off at once, from any state (`GraspMachine::estop`) |

use super::grasp::GraspState;
use crate::servo::{mx64, ActuatorError, HardwareAlert};
use crate::units::Milliamps;
use crate::validate::Invalid;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// `[safety]`: limits no setting can lift.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Absolute ceiling for any grip current setting of this installation.
    pub hard_max_current_ma: Milliamps,
}

impl Default for Config {
    fn default() -> Self {
        Config { hard_max_current_ma: Milliamps(2000) }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), Invalid> {
        let hard = self.hard_max_current_ma;
        // The MX-64's own limit: the largest Current Limit register value.
        let servo_max = mx64::current_from_raw(mx64::CURRENT_LIMIT_MAX);
        if hard.0 <= 0 || hard > servo_max {
            return Err(Invalid::new(
                "hard_max_current_ma",
                hard.0,
                format!("must be between 1 and {} mA (the MX-64's current limit)", servo_max.0),
            ));
        }
        Ok(())
    }
}

/// What a failed status read means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReadFailure {
    /// Line noise so far: reads have failed for this long, too short to be a fault.
    Noise { failing_for: Duration },
    /// Reads have failed for long enough: the servo is gone.
    Fault,
}

/// One lost answer is line noise; answers lost for half a tick period or more (so two reads at
/// least: on the regular grid, two ticks in a row) are a fault. Time, not a count: a frame's
/// early tick can read again a millisecond later, inside the same burst of noise.
#[derive(Clone, Debug)]
pub struct ServoReads {
    fault_after: Duration,
    /// Since when status reads fail (the first of the failed reads in a row).
    failing_since: Option<Instant>,
}

impl ServoReads {
    pub fn new(tick: Duration) -> ServoReads {
        ServoReads { fault_after: tick / 2, failing_since: None }
    }

    /// A read answered: the failures, if any, are over.
    pub fn answered(&mut self) {
        self.failing_since = None;
    }

    /// A read failed at `now`.
    pub fn failed(&mut self, now: Instant) -> ReadFailure {
        let failing_for = now.saturating_duration_since(*self.failing_since.get_or_insert(now));
        if failing_for >= self.fault_after {
            ReadFailure::Fault
        } else {
            ReadFailure::Noise { failing_for }
        }
    }
}

/// A new hardware alert, on its rising edge only: one still latched while a reset reboots the
/// servo is not a second fault.
pub fn new_alert(before: Option<HardwareAlert>, now: Option<HardwareAlert>) -> Option<HardwareAlert> {
    match (now, before) {
        (Some(alert), None) => Some(alert),
        _ => None,
    }
}

/// Why the finger faults, as data; its message, for the fault state and the event log, says
/// what happened and what to do.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Fault {
    /// The servo failed (see [`Fault::torque_off`]).
    #[error("{0}{advice}", advice = if .0.is_hardware() { "" } else { "; check the servo power and cable" })]
    Servo(ActuatorError),
    /// A release that did not open the finger in time.
    #[error("the finger did not open within {} ms (closure {closure:.2}): torque is off; check the tendon and the servo", .after.as_millis())]
    ReleaseTimedOut { after: Duration, closure: f32 },
}

impl Fault {
    /// Whether the torque goes off: on a servo's hardware error (it has dropped its torque
    /// already) and on a release that did not open. A servo that only stopped answering keeps
    /// its goals: it may still be holding the object.
    pub fn torque_off(&self) -> bool {
        match self {
            Fault::Servo(e) => e.is_hardware(),
            Fault::ReleaseTimedOut { .. } => true,
        }
    }
}

/// How the finger answers a servo failure.
pub fn on_servo_failure(e: &ActuatorError) -> Fault {
    Fault::Servo(e.clone())
}

/// Whether the tactile sensor is delivering, and the alarm while it is not.
#[derive(Clone, Debug)]
pub struct SensorWatch {
    timeout: Duration,
    /// While the sensor is gone: the alarm text and since when.
    lost: Option<(String, Instant)>,
}

impl SensorWatch {
    pub fn new(timeout: Duration) -> SensorWatch {
        SensorWatch { timeout, lost: None }
    }

    /// The alarm while the sensor is gone.
    pub fn alarm(&self) -> Option<&str> {
        self.lost.as_ref().map(|(a, _)| a.as_str())
    }

    /// A frame arrived at `now`: how long the sensor had been gone, if it had.
    pub fn frame(&mut self, now: Instant) -> Option<Duration> {
        self.lost.take().map(|(_, since)| now.saturating_duration_since(since))
    }

    /// No frame this poll: why that is a loss, once the last frame is `timeout` old.
    pub fn silence(&self, now: Instant, last_frame_at: Instant) -> Option<String> {
        let silent = now.saturating_duration_since(last_frame_at);
        (silent > self.timeout).then(|| format!("no tactile frame for {} ms", silent.as_millis()))
    }

    /// The sensor is gone (`why`): the alarm to raise, once per loss. `holding`: the grip held
    /// meanwhile, when a grasp is in progress.
    pub fn lost(&mut self, now: Instant, why: &str, holding: Option<Milliamps>) -> Option<String> {
        if self.lost.is_some() {
            return None;
        }
        let alarm = match holding {
            Some(grip) => {
                format!("{why}: grip held at {grip}, slip detection paused until frames return; check the sensor cable")
            }
            None => format!("{why}: grasps cannot start until frames return; check the sensor cable"),
        };
        self.lost = Some((alarm.clone(), now));
        Some(alarm)
    }

    /// Without frames a grasp in progress is frozen: it keeps its grip (opening or squeezing
    /// blind are both worse) until frames return. Releasing needs no frames and goes on.
    pub fn freezes(&self, state: GraspState) -> bool {
        self.lost.is_some() && state.is_grasping()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::bus::BusError;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn one_lost_answer_is_noise_and_answers_lost_for_half_a_tick_are_a_fault() {
        let t0 = Instant::now();
        let mut reads = ServoReads::new(10 * MS);
        assert_eq!(reads.failed(t0), ReadFailure::Noise { failing_for: Duration::ZERO });
        // A frame's early tick reads again a millisecond later, in the same burst of noise.
        assert_eq!(reads.failed(t0 + MS), ReadFailure::Noise { failing_for: MS });
        assert_eq!(reads.failed(t0 + 5 * MS), ReadFailure::Fault, "failing for half a tick");
        reads.answered();
        assert_eq!(reads.failed(t0 + 6 * MS), ReadFailure::Noise { failing_for: Duration::ZERO }, "counts afresh");
        // On the regular grid: two failed ticks in a row fault.
        let mut reads = ServoReads::new(10 * MS);
        assert!(matches!(reads.failed(t0), ReadFailure::Noise { .. }));
        assert_eq!(reads.failed(t0 + 10 * MS), ReadFailure::Fault);
    }

    #[test]
    fn an_alert_faults_on_its_rising_edge_only() {
        let o = Some(HardwareAlert::Overload);
        assert_eq!(new_alert(None, o), o);
        assert_eq!(new_alert(o, o), None, "still latched while the reset reboots the servo");
        assert_eq!(new_alert(o, None), None);
        assert_eq!(new_alert(None, None), None);
    }

    #[test]
    fn a_hardware_error_drops_torque_and_a_silent_servo_keeps_its_goals() {
        let hw =
            on_servo_failure(&ActuatorError::Hardware(crate::servo::HardwareFault::Alert(HardwareAlert::Overload)));
        assert!(hw.torque_off() && hw.to_string().contains("overload"), "{hw:?}");
        let timeout =
            BusError::Timeout { port: "/dev/ttyUSB0".into(), id: 1, instruction: "READ", timeout_ms: 2.0, attempts: 1 };
        let silent = on_servo_failure(&ActuatorError::NoResponse(timeout));
        assert!(!silent.torque_off(), "{silent:?}");
        assert!(silent.to_string().ends_with("check the servo power and cable"), "{silent}");
    }

    #[test]
    fn a_lost_sensor_raises_one_alarm_freezes_a_grasp_and_says_when_it_is_back() {
        let t0 = Instant::now();
        let mut watch = SensorWatch::new(500 * MS);
        assert_eq!(watch.silence(t0 + 500 * MS, t0), None, "not past the timeout yet");
        let why = watch.silence(t0 + 501 * MS, t0).unwrap();
        assert_eq!(why, "no tactile frame for 501 ms");
        let alarm = watch.lost(t0 + 501 * MS, &why, Some(Milliamps(700))).unwrap();
        assert!(alarm.contains("grip held at 700 mA") && alarm.contains("check the sensor cable"), "{alarm}");
        assert_eq!(watch.lost(t0 + 600 * MS, "camera read failed", None), None, "one alarm per loss");
        assert_eq!(watch.alarm(), Some(alarm.as_str()));
        assert!(watch.freezes(GraspState::Holding) && watch.freezes(GraspState::Closing));
        assert!(!watch.freezes(GraspState::Releasing), "opening needs no frames");
        assert!(!watch.freezes(GraspState::Idle));
        assert_eq!(watch.frame(t0 + 801 * MS), Some(300 * MS));
        assert_eq!(watch.alarm(), None);
        assert!(!watch.freezes(GraspState::Holding));
        assert_eq!(watch.frame(t0 + 900 * MS), None, "back once");
        let idle = watch.lost(t0 + 2000 * MS, "camera read failed", None).unwrap();
        assert!(idle.contains("grasps cannot start until frames return"), "{idle}");
    }

    #[test]
    fn the_hard_ceiling_is_within_what_the_mx64_allows() {
        assert!(Config::default().validate().is_ok());
        for bad in [0, -5, 6_600] {
            let e = Config { hard_max_current_ma: Milliamps(bad) }.validate().unwrap_err();
            assert_eq!(e.key, "hard_max_current_ma");
        }
        assert!(Config { hard_max_current_ma: Milliamps(6_500) }.validate().is_ok());
    }
}
