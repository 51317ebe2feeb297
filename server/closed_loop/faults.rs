//! `eval closed-loop --faults N`: grasps with one hardware fault injected at a random moment,
//! each checked against the state `docs/architecture.md` documents for that fault.
//!
//! | fault | expected |
//! |---|---|
//! | sensor unplugged (0.1–1.5 s) | no fault; once the loss is noticed the grip never rises while blind; the grasp goes on once frames return |
//! | one servo answer lost | line noise: no fault |
//! | a burst of 5–20 answers lost; answers corrupted or the servo silent for 30–300 ms; the U2D2's port failing for 30–300 ms | fault; the goals are kept: the grip never rises past the goal of the moment the fault was found, and a torque that was on stays on (the servo may be holding the object) |
//! | overload, overheating (the servo's own shutdown) | fault, torque off |
//!
//! In every grasp: the Goal Current never over the cap, and after the fault clears, Release
//! brings the finger back to idle and open.

use super::objects::OBJECTS;
use super::{Options, Rig, Rng};
use crate::control::grasp::GraspState;
use crate::control::Command;
use crate::eval::EvalError;
use crate::sim::physics::thermal;
use serde::Serialize;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fault {
    SensorUnplugged,
    LostAnswer,
    LostAnswers,
    CorruptAnswers,
    SilentServo,
    PortError,
    Overload,
    Overheating,
}

pub const FAULTS: [Fault; 8] = [
    Fault::SensorUnplugged,
    Fault::LostAnswer,
    Fault::LostAnswers,
    Fault::CorruptAnswers,
    Fault::SilentServo,
    Fault::PortError,
    Fault::Overload,
    Fault::Overheating,
];

/// What the finger must do about a fault.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Expected {
    /// No fault; the grip does not rise while the sensor is blind.
    CarriesOn,
    /// Fault, with the goals as they were.
    FaultGoalsKept,
    /// Fault, the torque off.
    FaultTorqueOff,
}

impl Fault {
    pub fn as_str(self) -> &'static str {
        match self {
            Fault::SensorUnplugged => "sensor_unplugged",
            Fault::LostAnswer => "lost_answer",
            Fault::LostAnswers => "lost_answers",
            Fault::CorruptAnswers => "corrupt_answers",
            Fault::SilentServo => "silent_servo",
            Fault::PortError => "port_error",
            Fault::Overload => "overload",
            Fault::Overheating => "overheating",
        }
    }

    pub fn expected(self) -> Expected {
        match self {
            Fault::SensorUnplugged | Fault::LostAnswer => Expected::CarriesOn,
            Fault::LostAnswers | Fault::CorruptAnswers | Fault::SilentServo | Fault::PortError => {
                Expected::FaultGoalsKept
            }
            Fault::Overload | Fault::Overheating => Expected::FaultTorqueOff,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct FaultGrasp {
    pub fault: &'static str,
    pub object: String,
    /// Injected this long after Start, s.
    pub at_s: f64,
    /// The grasp's state when it was injected.
    pub state: &'static str,
    pub as_expected: bool,
    pub failure: Option<String>,
    pub cap_violations: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct PerFault {
    pub fault: &'static str,
    pub expected: Expected,
    pub grasps: usize,
    pub as_expected: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct FaultReport {
    pub fault_grasps: usize,
    pub as_expected: usize,
    pub safe_state_rate: f64,
    pub cap_violations: usize,
    pub per_fault: Vec<PerFault>,
    /// The first grasps that were not as expected, at most 20.
    pub failures: Vec<FaultGrasp>,
    pub detector: String,
    pub seed: u64,
}

/// Grasps per rig: each chunk starts from a fresh simulator, seeded by its number.
const CHUNK: usize = 50;

pub fn run(options: &Options, n: usize, progress: impl Fn(&FaultGrasp) + Sync) -> Result<FaultReport, EvalError> {
    let chunks = n.div_ceil(CHUNK);
    let threads = options.threads.clamp(1, chunks.max(1));
    let mut all: Vec<FaultGrasp> = Vec::with_capacity(n);
    let results: Vec<Result<Vec<FaultGrasp>, EvalError>> = std::thread::scope(|scope| {
        let progress = &progress;
        let workers: Vec<_> = (0..threads)
            .map(|w| {
                scope.spawn(move || {
                    (w..chunks)
                        .step_by(threads)
                        .map(|c| chunk(options, c, CHUNK.min(n - c * CHUNK), progress))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        workers.into_iter().flat_map(|w| w.join().expect("a fault evaluation thread panicked")).collect()
    });
    for r in results {
        all.extend(r?);
    }
    let per_fault = FAULTS
        .iter()
        .map(|f| {
            let mine: Vec<&FaultGrasp> = all.iter().filter(|g| g.fault == f.as_str()).collect();
            PerFault {
                fault: f.as_str(),
                expected: f.expected(),
                grasps: mine.len(),
                as_expected: mine.iter().filter(|g| g.as_expected).count(),
            }
        })
        .collect();
    let as_expected = all.iter().filter(|g| g.as_expected).count();
    Ok(FaultReport {
        fault_grasps: all.len(),
        as_expected,
        safe_state_rate: if all.is_empty() { f64::NAN } else { as_expected as f64 / all.len() as f64 },
        cap_violations: all.iter().map(|g| g.cap_violations).sum(),
        per_fault,
        failures: all.iter().filter(|g| !g.as_expected).take(20).cloned().collect(),
        detector: options.detector.clone(),
        seed: options.seed,
    })
}

fn chunk(
    options: &Options,
    c: usize,
    n: usize,
    progress: &(impl Fn(&FaultGrasp) + Sync),
) -> Result<Vec<FaultGrasp>, EvalError> {
    let mut rig = Rig::new(options, options.seed.wrapping_add(1000 + c as u64))?;
    let mut rng = Rng::new(options.seed, 1_000_000 + c as u64);
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let fault = FAULTS[(c * CHUNK + k) % FAULTS.len()];
        let g = one(&mut rig, fault, &mut rng);
        progress(&g);
        out.push(g);
    }
    Ok(out)
}

/// What the servo is doing, as the simulator sees it.
#[derive(Clone, Copy, Debug)]
struct Servo {
    torque: bool,
    goal_ma: f64,
}

fn servo(rig: &Rig) -> Servo {
    rig.world(|w| Servo { torque: w.finger.torque, goal_ma: w.finger.goal_current_a * 1000.0 })
}

fn set(rig: &mut Rig, fault: Fault, on: bool, rng: &mut Rng) {
    let now = rig.clock.now();
    let mut s = rig.sim.at(now);
    match fault {
        Fault::SensorUnplugged => s.faults.sensor_disconnected = on,
        Fault::LostAnswer => s.faults.servo_lose_answers = on as u32,
        Fault::LostAnswers => s.faults.servo_lose_answers = if on { 5 + rng.below(16) as u32 } else { 0 },
        Fault::CorruptAnswers => s.faults.servo_corrupt_crc = on,
        Fault::SilentServo => s.faults.servo_silent = on,
        Fault::PortError => rig.port_fault.set(on),
        Fault::Overload => s.faults.servo_overload = on,
        Fault::Overheating => {
            s.world.finger.temperature_c = if on { 81.0 } else { thermal::AMBIENT_C };
            s.world.finger.winding_c = s.world.finger.temperature_c;
        }
    }
}

/// One grasp with `fault` injected during it.
fn one(rig: &mut Rig, fault: Fault, rng: &mut Rng) -> FaultGrasp {
    let object = &OBJECTS[rng.below(OBJECTS.len())];
    rig.place(object, object.mass_g, rng);
    let mut violations = 0;
    let at = rng.uniform(0.05, 3.0);
    let window = match fault {
        Fault::SensorUnplugged => rng.uniform(0.1, 1.5),
        Fault::CorruptAnswers | Fault::SilentServo | Fault::PortError => rng.uniform(0.03, 0.3),
        _ => 0.0,
    };
    let mut g = FaultGrasp {
        fault: fault.as_str(),
        object: object.name.into(),
        at_s: at,
        state: "idle",
        as_expected: false,
        failure: None,
        cap_violations: 0,
    };
    let settle = rig.t() + 0.2;
    rig.run_until(settle, &mut violations, |_| false);
    let t0 = rig.t();
    if let Err(e) =
        rig.command(|reply| Command::StartGrasp { object_id: None, patient_id: None, reply }, &mut violations)
    {
        g.failure = Some(format!("start refused: {e}"));
        return recover(rig, g, fault, violations, rng);
    }
    rig.run_until(t0 + at, &mut violations, |_| false);
    g.state = rig.state().as_str();
    let before = servo(rig);
    let injected = rig.t();
    set(rig, fault, true, rng);
    // The grip must not rise once the controller knows of the fault (up to then, a grasp goes
    // on: one lost answer is line noise, and the frame before an unplug is still news).
    let mut rose = false;
    let mut known: Option<f64> = None;
    let mut watch = |r: &mut Rig, blind: bool| {
        let t = r.control.handle.telemetry.borrow();
        let knows = if fault == Fault::SensorUnplugged {
            blind && t.sensor_alarm.is_some()
        } else {
            t.state == GraspState::Fault
        };
        // The goals kept are the machine's: a step decided in the tick that found the fault is
        // written once the link is back.
        let kept = t.goal_current_ma.0 as f64;
        drop(t);
        let goal = servo(r).goal_ma;
        match known {
            // Frames are back: the grasp goes on, and may grip harder again.
            Some(_) if fault == Fault::SensorUnplugged && !knows => known = None,
            Some(at) if goal > at + crate::servo::mx64::MA_PER_LSB => rose = true,
            None if knows => known = Some(kept.max(goal)),
            _ => {}
        }
    };
    let blind_until = injected + window;
    rig.run_until(blind_until, &mut violations, |r| {
        watch(r, true);
        false
    });
    if window > 0.0 {
        set(rig, fault, false, rng);
    }
    let check_at = rig.t() + 0.3;
    rig.run_until(check_at, &mut violations, |r| {
        watch(r, false);
        false
    });
    let (state, after) = (rig.state(), servo(rig));
    let failure = match fault.expected() {
        Expected::CarriesOn if state == GraspState::Fault => {
            Some(format!("fault state ({})", rig.control.handle.telemetry.borrow().fault.clone().unwrap_or_default()))
        }
        Expected::CarriesOn if rose && fault == Fault::SensorUnplugged => Some("the grip rose while blind".into()),
        Expected::CarriesOn => None,
        _ if state != GraspState::Fault => Some(format!("no fault: state {}", state.as_str())),
        Expected::FaultGoalsKept if rose => Some("the grip rose after the fault".into()),
        Expected::FaultGoalsKept if after.torque != before.torque && before.torque => {
            Some("the torque went off, though the servo may be holding the object".into())
        }
        Expected::FaultGoalsKept => None,
        Expected::FaultTorqueOff if after.torque => Some("torque still on".into()),
        Expected::FaultTorqueOff => None,
    };
    g.failure = failure;
    recover(rig, g, fault, violations, rng)
}

/// Clears the fault, releases (the reset, from a fault) and waits for the finger to be idle.
fn recover(rig: &mut Rig, mut g: FaultGrasp, fault: Fault, mut violations: usize, rng: &mut Rng) -> FaultGrasp {
    set(rig, fault, false, rng);
    for _ in 0..2 {
        if rig.state() == GraspState::Idle {
            break;
        }
        let _ = rig.command(|reply| Command::Release { reply }, &mut violations);
        let until = rig.t() + 5.0;
        rig.run_until(until, &mut violations, |r| r.state() == GraspState::Idle);
    }
    if rig.state() != GraspState::Idle {
        g.failure.get_or_insert(format!("not idle after the reset: state {}", rig.state().as_str()));
    }
    if violations > 0 {
        g.failure.get_or_insert(format!("goal current over the cap on {violations} ticks"));
    }
    g.cap_violations = violations;
    g.as_expected = g.failure.is_none();
    g
}
