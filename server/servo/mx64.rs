//! The MX-64(2.0) control table (firmware 2.0, model 311), with units.
//!
//! Source: ROBOTIS e-Manual, "MX-64(2.0)". Addresses ≤ 63 are EEPROM: writable only while
//! Torque Enable (64) is 0. Raw register values are converted to units at this edge: the rest of
//! the program speaks mA, °C and closure.

use crate::units::Milliamps;

/// Model number of an MX-64 running Protocol 2.0 firmware.
pub const MODEL_NUMBER: u16 = 311;
/// Model number an MX-64 reports with its factory Protocol 1.0 firmware.
pub const MODEL_NUMBER_PROTOCOL_1: u16 = 310;
/// Present/Goal Current resolution.
pub const MA_PER_LSB: f64 = 3.36;
/// Factory Current Limit (≈ 6.5 A).
pub const CURRENT_LIMIT_MAX: i64 = 1941;
/// Position resolution: 4096 ticks per turn, 0.088° per tick.
pub const TICKS_PER_TURN: i64 = 4096;
/// Last EEPROM address.
pub const EEPROM_END: u16 = 63;
/// Size of the control table.
pub const TABLE_SIZE: usize = 147;

/// Where the finger's tendon range lies in Goal/Present Position ticks: closure 0 (open) at
/// `open`, closure 1 (fully closed) at `closed`. Multi-turn, as mode 5 allows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TendonRange {
    pub open: i64,
    pub closed: i64,
}

impl Default for TendonRange {
    /// One and a half turns of the spool from the centre position.
    fn default() -> Self {
        TendonRange { open: 2048, closed: 2048 + 3 * TICKS_PER_TURN / 2 }
    }
}

impl TendonRange {
    pub fn ticks_of(&self, closure: crate::units::Closure) -> i64 {
        self.open + ((self.closed - self.open) as f64 * closure.0.clamp(0.0, 1.0) as f64).round() as i64
    }

    pub fn closure_of(&self, ticks: i64) -> crate::units::Closure {
        crate::units::Closure(((ticks - self.open) as f64 / (self.closed - self.open) as f64) as f32)
    }
}

/// Operating modes (address 11).
pub mod mode {
    pub const CURRENT: u8 = 0;
    pub const VELOCITY: u8 = 1;
    pub const POSITION: u8 = 3;
    pub const EXTENDED_POSITION: u8 = 4;
    pub const CURRENT_BASED_POSITION: u8 = 5;
    pub const PWM: u8 = 16;
}

/// Hardware Error Status bits (address 70) and Shutdown bits (address 63).
pub mod hw_error {
    pub const INPUT_VOLTAGE: u8 = 1 << 0;
    pub const OVERHEATING: u8 = 1 << 2;
    pub const MOTOR_ENCODER: u8 = 1 << 3;
    pub const ELECTRICAL_SHOCK: u8 = 1 << 4;
    pub const OVERLOAD: u8 = 1 << 5;
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    Read,
    ReadWrite,
}

/// One register of the control table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Register {
    pub name: &'static str,
    pub addr: u16,
    pub size: u8,
    pub access: Access,
    /// Valid range of a write (signed registers are sign-extended).
    pub min: i64,
    pub max: i64,
    /// Factory value.
    pub default: i64,
}

impl Register {
    const fn new(
        name: &'static str,
        addr: u16,
        size: u8,
        access: Access,
        min: i64,
        max: i64,
        default: i64,
    ) -> Register {
        Register { name, addr, size, access, min, max, default }
    }

    pub fn is_eeprom(&self) -> bool {
        self.addr <= EEPROM_END
    }

    pub fn is_signed(&self) -> bool {
        self.min < 0
    }

    /// Decodes this register's little-endian bytes.
    pub fn decode(&self, bytes: &[u8]) -> i64 {
        let mut v: u64 = 0;
        for (i, b) in bytes.iter().take(self.size as usize).enumerate() {
            v |= (*b as u64) << (8 * i);
        }
        if self.is_signed() {
            let bits = 8 * self.size as u32;
            ((v << (64 - bits)) as i64) >> (64 - bits)
        } else {
            v as i64
        }
    }

    /// Little-endian bytes of `value` for this register.
    pub fn encode(&self, value: i64) -> Vec<u8> {
        (value as u64).to_le_bytes()[..self.size as usize].to_vec()
    }
}

use Access::{Read as R, ReadWrite as RW};

pub const MODEL: Register = Register::new("Model Number", 0, 2, R, 0, 65535, MODEL_NUMBER as i64);
pub const MODEL_INFORMATION: Register = Register::new("Model Information", 2, 4, R, 0, u32::MAX as i64, 0);
pub const FIRMWARE_VERSION: Register = Register::new("Firmware Version", 6, 1, R, 0, 255, 41);
pub const ID: Register = Register::new("ID", 7, 1, RW, 0, 252, 1);
pub const BAUD_RATE: Register = Register::new("Baud Rate", 8, 1, RW, 0, 7, 1);
pub const RETURN_DELAY_TIME: Register = Register::new("Return Delay Time", 9, 1, RW, 0, 254, 250);
pub const DRIVE_MODE: Register = Register::new("Drive Mode", 10, 1, RW, 0, 5, 0);
pub const OPERATING_MODE: Register = Register::new("Operating Mode", 11, 1, RW, 0, 16, 3);
pub const SECONDARY_ID: Register = Register::new("Secondary ID", 12, 1, RW, 0, 255, 255);
pub const PROTOCOL_TYPE: Register = Register::new("Protocol Type", 13, 1, RW, 1, 2, 2);
pub const HOMING_OFFSET: Register = Register::new("Homing Offset", 20, 4, RW, -1_044_479, 1_044_479, 0);
pub const MOVING_THRESHOLD: Register = Register::new("Moving Threshold", 24, 4, RW, 0, 1023, 10);
pub const TEMPERATURE_LIMIT: Register = Register::new("Temperature Limit", 31, 1, RW, 0, 100, 80);
pub const MAX_VOLTAGE_LIMIT: Register = Register::new("Max Voltage Limit", 32, 2, RW, 95, 160, 160);
pub const MIN_VOLTAGE_LIMIT: Register = Register::new("Min Voltage Limit", 34, 2, RW, 95, 160, 95);
pub const PWM_LIMIT: Register = Register::new("PWM Limit", 36, 2, RW, 0, 885, 885);
pub const CURRENT_LIMIT: Register = Register::new("Current Limit", 38, 2, RW, 0, CURRENT_LIMIT_MAX, CURRENT_LIMIT_MAX);
pub const ACCELERATION_LIMIT: Register = Register::new("Acceleration Limit", 40, 4, RW, 0, 32767, 32767);
pub const VELOCITY_LIMIT: Register = Register::new("Velocity Limit", 44, 4, RW, 0, 1023, 285);
pub const MAX_POSITION_LIMIT: Register = Register::new("Max Position Limit", 48, 4, RW, 0, 4095, 4095);
pub const MIN_POSITION_LIMIT: Register = Register::new("Min Position Limit", 52, 4, RW, 0, 4095, 0);
pub const SHUTDOWN: Register = Register::new("Shutdown", 63, 1, RW, 0, 255, 0x34);
pub const TORQUE_ENABLE: Register = Register::new("Torque Enable", 64, 1, RW, 0, 1, 0);
pub const LED: Register = Register::new("LED", 65, 1, RW, 0, 1, 0);
pub const STATUS_RETURN_LEVEL: Register = Register::new("Status Return Level", 68, 1, RW, 0, 2, 2);
pub const REGISTERED_INSTRUCTION: Register = Register::new("Registered Instruction", 69, 1, R, 0, 1, 0);
pub const HARDWARE_ERROR_STATUS: Register = Register::new("Hardware Error Status", 70, 1, R, 0, 255, 0);
pub const VELOCITY_I_GAIN: Register = Register::new("Velocity I Gain", 76, 2, RW, 0, 16383, 1920);
pub const VELOCITY_P_GAIN: Register = Register::new("Velocity P Gain", 78, 2, RW, 0, 16383, 100);
pub const POSITION_D_GAIN: Register = Register::new("Position D Gain", 80, 2, RW, 0, 16383, 0);
pub const POSITION_I_GAIN: Register = Register::new("Position I Gain", 82, 2, RW, 0, 16383, 0);
pub const POSITION_P_GAIN: Register = Register::new("Position P Gain", 84, 2, RW, 0, 16383, 850);
pub const FEEDFORWARD_2ND_GAIN: Register = Register::new("Feedforward 2nd Gain", 88, 2, RW, 0, 16383, 0);
pub const FEEDFORWARD_1ST_GAIN: Register = Register::new("Feedforward 1st Gain", 90, 2, RW, 0, 16383, 0);
/// The Bus Watchdog's unit; it reads 0xFF (−1) once it has fired.
pub const BUS_WATCHDOG_UNIT_MS: u128 = 20;
pub const BUS_WATCHDOG_FIRED: u8 = 0xFF;
pub const BUS_WATCHDOG: Register = Register::new("Bus Watchdog", 98, 1, RW, 0, 127, 0);
pub const GOAL_PWM: Register = Register::new("Goal PWM", 100, 2, RW, -885, 885, 885);
pub const GOAL_CURRENT: Register =
    Register::new("Goal Current", 102, 2, RW, -CURRENT_LIMIT_MAX, CURRENT_LIMIT_MAX, CURRENT_LIMIT_MAX);
pub const GOAL_VELOCITY: Register = Register::new("Goal Velocity", 104, 4, RW, -1023, 1023, 0);
pub const PROFILE_ACCELERATION: Register = Register::new("Profile Acceleration", 108, 4, RW, 0, 32767, 0);
pub const PROFILE_VELOCITY: Register = Register::new("Profile Velocity", 112, 4, RW, 0, 32767, 0);
pub const GOAL_POSITION: Register = Register::new("Goal Position", 116, 4, RW, -1_048_575, 1_048_575, 0);
pub const REALTIME_TICK: Register = Register::new("Realtime Tick", 120, 2, R, 0, 32767, 0);
pub const MOVING: Register = Register::new("Moving", 122, 1, R, 0, 1, 0);
pub const MOVING_STATUS: Register = Register::new("Moving Status", 123, 1, R, 0, 255, 0);
pub const PRESENT_PWM: Register = Register::new("Present PWM", 124, 2, R, -885, 885, 0);
pub const PRESENT_CURRENT: Register = Register::new("Present Current", 126, 2, R, -32768, 32767, 0);
pub const PRESENT_VELOCITY: Register =
    Register::new("Present Velocity", 128, 4, R, i32::MIN as i64, i32::MAX as i64, 0);
pub const PRESENT_POSITION: Register =
    Register::new("Present Position", 132, 4, R, i32::MIN as i64, i32::MAX as i64, 0);
pub const VELOCITY_TRAJECTORY: Register =
    Register::new("Velocity Trajectory", 136, 4, R, i32::MIN as i64, i32::MAX as i64, 0);
pub const POSITION_TRAJECTORY: Register =
    Register::new("Position Trajectory", 140, 4, R, i32::MIN as i64, i32::MAX as i64, 0);
pub const PRESENT_INPUT_VOLTAGE: Register = Register::new("Present Input Voltage", 144, 2, R, 0, 65535, 120);
pub const PRESENT_TEMPERATURE: Register = Register::new("Present Temperature", 146, 1, R, 0, 255, 30);

/// Every register, in address order.
pub const REGISTERS: &[Register] = &[
    MODEL,
    MODEL_INFORMATION,
    FIRMWARE_VERSION,
    ID,
    BAUD_RATE,
    RETURN_DELAY_TIME,
    DRIVE_MODE,
    OPERATING_MODE,
    SECONDARY_ID,
    PROTOCOL_TYPE,
    HOMING_OFFSET,
    MOVING_THRESHOLD,
    TEMPERATURE_LIMIT,
    MAX_VOLTAGE_LIMIT,
    MIN_VOLTAGE_LIMIT,
    PWM_LIMIT,
    CURRENT_LIMIT,
    ACCELERATION_LIMIT,
    VELOCITY_LIMIT,
    MAX_POSITION_LIMIT,
    MIN_POSITION_LIMIT,
    SHUTDOWN,
    TORQUE_ENABLE,
    LED,
    STATUS_RETURN_LEVEL,
    REGISTERED_INSTRUCTION,
    HARDWARE_ERROR_STATUS,
    VELOCITY_I_GAIN,
    VELOCITY_P_GAIN,
    POSITION_D_GAIN,
    POSITION_I_GAIN,
    POSITION_P_GAIN,
    FEEDFORWARD_2ND_GAIN,
    FEEDFORWARD_1ST_GAIN,
    BUS_WATCHDOG,
    GOAL_PWM,
    GOAL_CURRENT,
    GOAL_VELOCITY,
    PROFILE_ACCELERATION,
    PROFILE_VELOCITY,
    GOAL_POSITION,
    REALTIME_TICK,
    MOVING,
    MOVING_STATUS,
    PRESENT_PWM,
    PRESENT_CURRENT,
    PRESENT_VELOCITY,
    PRESENT_POSITION,
    VELOCITY_TRAJECTORY,
    POSITION_TRAJECTORY,
    PRESENT_INPUT_VOLTAGE,
    PRESENT_TEMPERATURE,
];

/// The contiguous status block read once per control tick: Present Current … Present Temperature.
pub const STATUS_BLOCK_START: u16 = PRESENT_CURRENT.addr;
pub const STATUS_BLOCK_LEN: u16 = PRESENT_TEMPERATURE.addr + 1 - PRESENT_CURRENT.addr;

/// The register starting at `addr`, if any.
pub fn register_at(addr: u16) -> Option<&'static Register> {
    REGISTERS.iter().find(|r| r.addr == addr)
}

/// Goal/Present Current in mA from the raw value.
pub fn current_from_raw(raw: i64) -> Milliamps {
    Milliamps((raw as f64 * MA_PER_LSB).round() as i32)
}

/// The raw Goal Current for `ma`, rounded towards zero so the cap is never exceeded.
pub fn current_to_raw(ma: Milliamps) -> i64 {
    (ma.0 as f64 / MA_PER_LSB).trunc() as i64
}

/// The baud rates of the Baud Rate register, by register value.
pub const BAUD_RATES: [u32; 8] = [9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000];

/// Baud rate of a Baud Rate register value.
pub fn baud_of(code: u8) -> Option<u32> {
    BAUD_RATES.get(code as usize).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_ordered_without_overlaps_and_fits() {
        for w in REGISTERS.windows(2) {
            assert!(w[0].addr + w[0].size as u16 <= w[1].addr, "{} overlaps {}", w[0].name, w[1].name);
        }
        let last = REGISTERS.last().unwrap();
        assert_eq!(last.addr as usize + last.size as usize, TABLE_SIZE);
        for r in REGISTERS {
            assert!((r.min..=r.max).contains(&r.default), "{} default out of range", r.name);
        }
    }

    #[test]
    fn status_block_spans_current_to_temperature() {
        assert_eq!((STATUS_BLOCK_START, STATUS_BLOCK_LEN), (126, 21));
    }

    #[test]
    fn signed_registers_round_trip() {
        assert_eq!(GOAL_CURRENT.decode(&GOAL_CURRENT.encode(-100)), -100);
        assert_eq!(PRESENT_POSITION.decode(&PRESENT_POSITION.encode(-70_000)), -70_000);
        assert_eq!(MODEL.decode(&[0x37, 0x01]), 311);
    }

    #[test]
    fn current_units() {
        assert_eq!(current_from_raw(1941), Milliamps(6522));
        assert_eq!(current_to_raw(Milliamps(500)), 148, "148 × 3.36 = 497 mA ≤ 500");
        assert!(current_from_raw(current_to_raw(Milliamps(1500))).0 <= 1500);
    }
}
