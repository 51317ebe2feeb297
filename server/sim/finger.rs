//! The simulated finger actuator: current-based position control on the simulator's physics,
//! with the servo faults the simulator can inject.

use super::Sim;
use crate::servo::{ActuatorError, ActuatorStatus, FingerActuator, HardwareAlert};
use crate::units::{Closure, Milliamps};
use std::time::Instant;

pub struct SimFinger {
    sim: Sim,
    noise: super::gel::Noise,
}

impl SimFinger {
    pub fn new(sim: Sim, seed: u64) -> SimFinger {
        SimFinger {
            sim,
            noise: super::gel::Noise::new(seed ^ 0x5E5E),
        }
    }

    fn check(&self) -> Result<(), ActuatorError> {
        let s = self.sim.at(Instant::now());
        if s.faults.servo_silent {
            return Err(ActuatorError::NoResponse(
                "simulated servo ID 1 is silent (injected fault)".into(),
            ));
        }
        Ok(())
    }
}

impl FingerActuator for SimFinger {
    fn name(&self) -> &str {
        "sim"
    }

    fn enable(&mut self) -> Result<(), ActuatorError> {
        self.check()?;
        let mut s = self.sim.at(Instant::now());
        if s.faults.servo_overload {
            return Err(ActuatorError::Hardware(format!(
                "{} (injected fault)",
                HardwareAlert::Overload
            )));
        }
        s.world.finger.torque = true;
        Ok(())
    }

    fn disable(&mut self) -> Result<(), ActuatorError> {
        self.check()?;
        self.sim.at(Instant::now()).world.finger.torque = false;
        Ok(())
    }

    fn set_goal_position(&mut self, goal: Closure) -> Result<(), ActuatorError> {
        self.check()?;
        self.sim.at(Instant::now()).world.finger.goal_closure = goal.0.clamp(0.0, 1.0) as f64;
        Ok(())
    }

    fn set_goal_current(&mut self, goal: Milliamps) -> Result<(), ActuatorError> {
        self.check()?;
        self.sim.at(Instant::now()).world.finger.goal_current_a = goal.0.max(0) as f64 / 1000.0;
        Ok(())
    }

    fn read_status(&mut self, now: Instant) -> Result<ActuatorStatus, ActuatorError> {
        let mut s = self.sim.at(now);
        if s.faults.servo_silent {
            return Err(ActuatorError::NoResponse(
                "simulated servo ID 1 is silent (injected fault)".into(),
            ));
        }
        // Like the MX-64's shutdown: an alert turns torque off until the servo is rebooted.
        let alert = s.faults.servo_overload.then_some(HardwareAlert::Overload);
        if alert.is_some() {
            s.world.finger.torque = false;
        }
        // The MX-64 reports current in 3.36 mA steps with a few LSB of noise.
        let lsb = (self.noise.next_u64() % 5) as f64 - 2.0;
        let ma = s.world.present_current() * 1000.0 + lsb * 3.36;
        Ok(ActuatorStatus {
            present_current: Milliamps(ma.round() as i32),
            closure: Closure(s.world.finger.closure as f32),
            torque_enabled: s.world.finger.torque,
            temperature_c: s.world.finger.temperature_c as f32,
            alert,
        })
    }
}
