//! A virtual MX-64(2.0): the control table's semantics over the simulator's physics, answering
//! Protocol 2.0 instruction packets as the servo does.
//!
//! - PING, READ, WRITE, REG_WRITE/ACTION, REBOOT, FACTORY_RESET, CLEAR, SYNC_READ/WRITE,
//!   BULK_READ/WRITE; broadcast where the protocol allows it; Status Return Level honoured.
//! - Writes are checked as the servo does: read-only registers and EEPROM with torque on give an
//!   access error, values outside a register's range a data range error, a Goal Current above the
//!   Current Limit a data limit error; nothing of a refused write is applied.
//! - Mode 5 dynamics come from `physics::World`: the finger moves towards Goal Position, its force
//!   is capped by Goal Current, Present Current follows the load; temperature rises with current.
//! - Hardware errors (overheating, injected overload) latch in Hardware Error Status, set the
//!   alert bit of every status packet and drop torque until REBOOT.
//! - The Bus Watchdog (98), as the e-Manual describes it: with torque on, an interval between
//!   instruction packets longer than its value × 20 ms fires it. The servo then stops where it
//!   is, the register reads 0xFF (−1), and the goal registers refuse writes (access error) until
//!   98 is written 0. [`VirtualMx64::watch`] is called between packets too, so it fires on time
//!   (within the pty's 20 ms read timeout) also when nothing more arrives.

use super::Sim;
use crate::servo::mx64::{self, hw_error, Register, TendonRange, REGISTERS, TABLE_SIZE};
use crate::servo::protocol::{inst, Packet, StatusError, BROADCAST_ID};
use crate::units::Closure;
use std::time::{Duration, Instant};

/// What an instruction produced.
enum Outcome {
    Reply(Vec<u8>),
    Error(StatusError),
    /// No status packet (broadcast, or a Status Return Level that does not answer).
    Silent,
}

pub struct VirtualMx64 {
    table: [u8; TABLE_SIZE],
    sim: Sim,
    range: TendonRange,
    registered: Option<Vec<u8>>,
    epoch: Instant,
    /// When the last instruction packet for this servo arrived (the Bus Watchdog's reference).
    last_packet: Instant,
    /// The time of the packet being answered (the wall clock on a pty, virtual in-process).
    now: Instant,
    noise: super::gel::Noise,
}

impl VirtualMx64 {
    pub fn new(sim: Sim, id: u8, range: TendonRange) -> VirtualMx64 {
        let mut v = VirtualMx64 {
            table: [0; TABLE_SIZE],
            sim,
            range,
            registered: None,
            epoch: Instant::now(),
            last_packet: Instant::now(),
            now: Instant::now(),
            noise: super::gel::Noise::new(id as u64 ^ 0x5E5E),
        };
        v.factory_reset(0xFF);
        v.set(&mx64::ID, id as i64);
        v.sync_goal_to_present();
        v
    }

    pub fn id(&self) -> u8 {
        self.table[mx64::ID.addr as usize]
    }

    /// Current value of a register.
    pub fn get(&self, r: &Register) -> i64 {
        r.decode(&self.table[r.addr as usize..][..r.size as usize])
    }

    fn set(&mut self, r: &Register, value: i64) {
        let bytes = r.encode(value);
        self.table[r.addr as usize..][..r.size as usize].copy_from_slice(&bytes);
    }

    fn factory_reset(&mut self, scope: u8) {
        let (id, baud) = (self.table[mx64::ID.addr as usize], self.table[mx64::BAUD_RATE.addr as usize]);
        for r in REGISTERS {
            self.set(r, r.default);
        }
        if scope == 0x01 || scope == 0x02 {
            self.set(&mx64::ID, id as i64);
        }
        if scope == 0x02 {
            self.set(&mx64::BAUD_RATE, baud as i64);
        }
        self.apply_torque(false);
    }

    /// RAM back to defaults, as after power-up.
    fn reboot(&mut self) {
        for r in REGISTERS.iter().filter(|r| !r.is_eeprom()) {
            self.set(r, r.default);
        }
        self.apply_torque(false);
        self.sync_goal_to_present();
    }

    fn sync_goal_to_present(&mut self) {
        let closure = self.sim.at(self.now).world.finger.closure;
        let ticks = self.range.ticks_of(Closure(closure as f32));
        self.set(&mx64::GOAL_POSITION, ticks);
        self.set(&mx64::PRESENT_POSITION, ticks);
        self.sim.at(self.now).world.finger.goal_closure = closure;
    }

    fn torque_on(&self) -> bool {
        self.get(&mx64::TORQUE_ENABLE) == 1
    }

    fn apply_torque(&mut self, on: bool) {
        self.set(&mx64::TORQUE_ENABLE, on as i64);
        self.sim.at(self.now).world.finger.torque = on;
    }

    /// Brings the present-value registers up to date with the physics at `now`, and latches
    /// hardware errors.
    fn refresh(&mut self, now: Instant) {
        let (current_a, closure, goal, torque, temperature, overload) = {
            let s = self.sim.at(now);
            let f = &s.world.finger;
            (s.world.present_current(), f.closure, f.goal_closure, f.torque, f.temperature_c, s.faults.servo_overload)
        };
        let position = self.range.ticks_of(Closure(closure as f32));
        self.set(&mx64::PRESENT_POSITION, position);
        self.set(&mx64::POSITION_TRAJECTORY, self.range.ticks_of(Closure(goal as f32)));
        // The current sensor reads a few LSB of noise.
        let noise = (self.noise.next_u64() % 5) as i64 - 2;
        let current = if torque { (current_a * 1000.0 / mx64::MA_PER_LSB).round() as i64 + noise } else { 0 };
        self.set(&mx64::PRESENT_CURRENT, current);
        self.set(&mx64::PRESENT_TEMPERATURE, temperature.round() as i64);
        self.set(&mx64::PRESENT_INPUT_VOLTAGE, 120);
        self.set(&mx64::REALTIME_TICK, (now.saturating_duration_since(self.epoch).as_millis() % 32768) as i64);
        let moving = torque && (self.get(&mx64::GOAL_POSITION) - position).abs() > self.get(&mx64::MOVING_THRESHOLD);
        self.set(&mx64::MOVING, moving as i64);
        let mut errors = self.get(&mx64::HARDWARE_ERROR_STATUS) as u8;
        if overload {
            errors |= hw_error::OVERLOAD;
        }
        if temperature >= self.get(&mx64::TEMPERATURE_LIMIT) as f64 {
            errors |= hw_error::OVERHEATING;
        }
        self.set(&mx64::HARDWARE_ERROR_STATUS, errors as i64);
        if errors & self.get(&mx64::SHUTDOWN) as u8 != 0 && self.torque_on() {
            self.apply_torque(false);
        }
    }

    /// Fires the Bus Watchdog if torque is on and no instruction arrived within its time.
    pub fn watch(&mut self, now: Instant) {
        let units = self.get(&mx64::BUS_WATCHDOG);
        if units == 0 || units == mx64::BUS_WATCHDOG_FIRED as i64 || !self.torque_on() {
            return;
        }
        let due = self.last_packet + Duration::from_millis(units as u64 * mx64::BUS_WATCHDOG_UNIT_MS as u64);
        if now <= due {
            return;
        }
        self.set(&mx64::BUS_WATCHDOG, mx64::BUS_WATCHDOG_FIRED as i64);
        // The servo stops where it is at that moment: the finger closes no further.
        let mut s = self.sim.at(due);
        s.world.finger.goal_closure = s.world.finger.closure;
    }

    fn watchdog_fired(&self) -> bool {
        self.get(&mx64::BUS_WATCHDOG) == mx64::BUS_WATCHDOG_FIRED as i64
    }

    /// Answers one instruction packet; `None` when the servo stays silent.
    pub fn handle(&mut self, p: &Packet, now: Instant) -> Option<Packet> {
        let id = self.id();
        let broadcast = p.id == BROADCAST_ID;
        if p.id != id && !broadcast {
            return None;
        }
        self.now = self.now.max(now);
        self.watch(now);
        self.last_packet = now;
        self.refresh(now);
        let outcome = match p.instruction {
            inst::PING => {
                let [lo, hi] = (self.get(&mx64::MODEL) as u16).to_le_bytes();
                Outcome::Reply(vec![lo, hi, self.get(&mx64::FIRMWARE_VERSION) as u8])
            }
            inst::READ if broadcast => Outcome::Silent,
            inst::READ => self.read(&p.params),
            inst::WRITE => self.write(&p.params),
            inst::REG_WRITE => match self.check_write(&p.params) {
                Ok(()) => {
                    self.registered = Some(p.params.clone());
                    self.set(&mx64::REGISTERED_INSTRUCTION, 1);
                    Outcome::Reply(vec![])
                }
                Err(e) => Outcome::Error(e),
            },
            inst::ACTION => match self.registered.take() {
                Some(params) => {
                    self.set(&mx64::REGISTERED_INSTRUCTION, 0);
                    self.write(&params)
                }
                None => Outcome::Error(StatusError::Instruction),
            },
            inst::REBOOT => {
                self.reboot();
                Outcome::Reply(vec![])
            }
            inst::FACTORY_RESET => match p.params.as_slice() {
                [scope @ (0x01 | 0x02 | 0xFF)] => {
                    self.factory_reset(*scope);
                    Outcome::Reply(vec![])
                }
                [_] => Outcome::Error(StatusError::DataRange),
                _ => Outcome::Error(StatusError::DataLength),
            },
            // Clears the multi-turn count; the simulated spool keeps its absolute position.
            inst::CLEAR => Outcome::Reply(vec![]),
            inst::SYNC_READ => self.sync_read(&p.params, id),
            inst::SYNC_WRITE => self.sync_write(&p.params, id),
            inst::BULK_READ => self.bulk_read(&p.params, id),
            inst::BULK_WRITE => self.bulk_write(&p.params, id),
            _ => Outcome::Error(StatusError::Instruction),
        };
        let is_read = matches!(p.instruction, inst::READ | inst::SYNC_READ | inst::BULK_READ);
        let level = self.get(&mx64::STATUS_RETURN_LEVEL);
        let answers = p.instruction == inst::PING || (is_read && level >= 1) || level >= 2;
        // Broadcast instructions are answered only by PING and the group reads.
        let answers = answers && (!broadcast || p.instruction == inst::PING || is_read);
        let alert = if self.get(&mx64::HARDWARE_ERROR_STATUS) != 0 { StatusError::ALERT_BIT } else { 0 };
        match outcome {
            Outcome::Silent => None,
            _ if !answers => None,
            Outcome::Reply(params) => Some(Packet::status(self.id(), alert, params)),
            Outcome::Error(e) => Some(Packet::status(self.id(), alert | e.code(), vec![])),
        }
    }

    /// The status a servo sends for a packet that arrived with a bad CRC.
    pub fn crc_error(&self) -> Packet {
        Packet::status(self.id(), StatusError::Crc.code(), vec![])
    }

    fn read(&self, params: &[u8]) -> Outcome {
        let [a0, a1, l0, l1] = params else { return Outcome::Error(StatusError::DataLength) };
        let (addr, len) = (u16::from_le_bytes([*a0, *a1]) as usize, u16::from_le_bytes([*l0, *l1]) as usize);
        if len == 0 || addr + len > TABLE_SIZE {
            return Outcome::Error(StatusError::Access);
        }
        Outcome::Reply(self.table[addr..addr + len].to_vec())
    }

    /// Checks a WRITE's parameters (address + data) without applying them.
    fn check_write(&self, params: &[u8]) -> Result<(), StatusError> {
        if params.len() < 3 {
            return Err(StatusError::DataLength);
        }
        let addr = u16::from_le_bytes([params[0], params[1]]) as usize;
        let data = &params[2..];
        if addr + data.len() > TABLE_SIZE {
            return Err(StatusError::Access);
        }
        let end = addr + data.len();
        // The torque state the write ends with decides whether EEPROM may be written: the servo
        // refuses EEPROM writes while torque is on.
        let torque = self.torque_on();
        for r in REGISTERS {
            let (ra, rend) = (r.addr as usize, r.addr as usize + r.size as usize);
            if rend <= addr || ra >= end {
                continue;
            }
            if r.access == mx64::Access::Read {
                return Err(StatusError::Access);
            }
            let goal =
                [mx64::GOAL_PWM.addr, mx64::GOAL_CURRENT.addr, mx64::GOAL_VELOCITY.addr, mx64::GOAL_POSITION.addr];
            if self.watchdog_fired() && goal.contains(&r.addr) {
                return Err(StatusError::Access);
            }
            if r.is_eeprom() && torque {
                return Err(StatusError::Access);
            }
            if ra < addr || rend > end {
                // Part of a multi-byte register: accepted as raw bytes, as the servo does.
                continue;
            }
            let value = r.decode(&data[ra - addr..rend - addr]);
            if !(r.min..=r.max).contains(&value) {
                return Err(StatusError::DataRange);
            }
            if r.addr == mx64::OPERATING_MODE.addr && ![0, 1, 3, 4, 5, 16].contains(&value) {
                return Err(StatusError::DataRange);
            }
            let limit_of = |lim: &Register| {
                let (la, ls) = (lim.addr as usize, lim.size as usize);
                if la >= addr && la + ls <= end {
                    lim.decode(&data[la - addr..la + ls - addr])
                } else {
                    self.get(lim)
                }
            };
            if r.addr == mx64::GOAL_CURRENT.addr && value.abs() > limit_of(&mx64::CURRENT_LIMIT) {
                return Err(StatusError::DataLimit);
            }
            if r.addr == mx64::GOAL_PWM.addr && value.abs() > limit_of(&mx64::PWM_LIMIT) {
                return Err(StatusError::DataLimit);
            }
        }
        Ok(())
    }

    fn write(&mut self, params: &[u8]) -> Outcome {
        if let Err(e) = self.check_write(params) {
            return Outcome::Error(e);
        }
        let addr = u16::from_le_bytes([params[0], params[1]]) as usize;
        let data = &params[2..];
        let old_mode = self.get(&mx64::OPERATING_MODE);
        self.table[addr..addr + data.len()].copy_from_slice(data);
        let touched = |r: &Register| (r.addr as usize) < addr + data.len() && r.addr as usize + r.size as usize > addr;
        if touched(&mx64::OPERATING_MODE) && self.get(&mx64::OPERATING_MODE) != old_mode {
            // The e-Manual: changing the mode resets Profile Acceleration.
            self.set(&mx64::PROFILE_ACCELERATION, 0);
        }
        if touched(&mx64::TORQUE_ENABLE) {
            let wanted = self.get(&mx64::TORQUE_ENABLE) == 1;
            if wanted && self.get(&mx64::HARDWARE_ERROR_STATUS) != 0 {
                // After a hardware-error shutdown only REBOOT restores torque.
                self.set(&mx64::TORQUE_ENABLE, 0);
                return Outcome::Error(StatusError::ResultFail);
            }
            self.apply_torque(wanted);
        }
        let now = self.now;
        if touched(&mx64::GOAL_CURRENT) {
            let amps = self.get(&mx64::GOAL_CURRENT).abs() as f64 * mx64::MA_PER_LSB / 1000.0;
            let t = self.sim.seconds(now);
            let finger = &mut self.sim.at(now).world.finger;
            (finger.goal_current_a, finger.goal_current_at) = (amps, t);
        }
        if touched(&mx64::GOAL_POSITION) {
            let closure = self.range.closure_of(self.get(&mx64::GOAL_POSITION)).0.clamp(0.0, 1.0);
            self.sim.at(now).world.finger.goal_closure = closure as f64;
        }
        Outcome::Reply(vec![])
    }

    fn sync_read(&self, params: &[u8], id: u8) -> Outcome {
        if params.len() < 5 {
            return Outcome::Error(StatusError::DataLength);
        }
        if !params[4..].contains(&id) {
            return Outcome::Silent;
        }
        self.read(&params[..4])
    }

    fn sync_write(&mut self, params: &[u8], id: u8) -> Outcome {
        if params.len() < 4 {
            return Outcome::Silent;
        }
        let len = u16::from_le_bytes([params[2], params[3]]) as usize;
        if len == 0 {
            return Outcome::Silent;
        }
        for chunk in params[4..].chunks(1 + len) {
            if chunk.len() == 1 + len && chunk[0] == id {
                let mut w = params[..2].to_vec();
                w.extend_from_slice(&chunk[1..]);
                // Sync writes have no status: a refused one is simply not applied.
                let _ = self.write(&w);
            }
        }
        Outcome::Silent
    }

    fn bulk_read(&self, params: &[u8], id: u8) -> Outcome {
        for chunk in params.chunks(5) {
            if chunk.len() == 5 && chunk[0] == id {
                return self.read(&chunk[1..]);
            }
        }
        Outcome::Silent
    }

    fn bulk_write(&mut self, params: &[u8], id: u8) -> Outcome {
        let mut rest = params;
        while rest.len() >= 5 {
            let len = u16::from_le_bytes([rest[3], rest[4]]) as usize;
            if rest.len() < 5 + len {
                break;
            }
            if rest[0] == id {
                let mut w = rest[1..3].to_vec();
                w.extend_from_slice(&rest[5..5 + len]);
                let _ = self.write(&w);
            }
            rest = &rest[5 + len..];
        }
        Outcome::Silent
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Config as SimConfig;

    fn servo() -> VirtualMx64 {
        VirtualMx64::new(Sim::new(&SimConfig::default(), Instant::now()), 1, TendonRange::default())
    }

    fn write(v: &mut VirtualMx64, r: &Register, value: i64) -> Option<Packet> {
        let mut params = r.addr.to_le_bytes().to_vec();
        params.extend(r.encode(value));
        v.handle(&Packet::instruction(1, inst::WRITE, params), Instant::now())
    }

    fn read(v: &mut VirtualMx64, r: &Register) -> i64 {
        let mut params = r.addr.to_le_bytes().to_vec();
        params.extend((r.size as u16).to_le_bytes());
        let reply = v.handle(&Packet::instruction(1, inst::READ, params), Instant::now()).unwrap();
        r.decode(&reply.params)
    }

    fn error_of(p: Option<Packet>) -> Option<StatusError> {
        StatusError::from_code(p.expect("a status packet").error.unwrap())
    }

    #[test]
    fn ping_reports_model_311() {
        let mut v = servo();
        let r = v.handle(&Packet::instruction(1, inst::PING, vec![]), Instant::now()).unwrap();
        assert_eq!(r.params[..2], 311u16.to_le_bytes());
        assert!(
            v.handle(&Packet::instruction(2, inst::PING, vec![]), Instant::now()).is_none(),
            "other IDs are silent"
        );
        assert!(v.handle(&Packet::instruction(BROADCAST_ID, inst::PING, vec![]), Instant::now()).is_some());
    }

    #[test]
    fn the_bus_watchdog_fires_after_its_time_without_a_packet_and_locks_the_goals() {
        let mut v = servo();
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let write_at = |v: &mut VirtualMx64, r: &Register, value: i64, t: Instant| {
            let mut params = r.addr.to_le_bytes().to_vec();
            params.extend(r.encode(value));
            error_of(v.handle(&Packet::instruction(1, inst::WRITE, params), t))
        };
        assert_eq!(write_at(&mut v, &mx64::BUS_WATCHDOG, 5, at(0)), None, "100 ms");
        v.watch(at(500));
        assert_eq!(v.get(&mx64::BUS_WATCHDOG), 5, "it watches only while torque is on");
        assert_eq!(write_at(&mut v, &mx64::TORQUE_ENABLE, 1, at(500)), None);
        for ms in [590, 680, 770] {
            v.watch(at(ms));
            assert_eq!(write_at(&mut v, &mx64::GOAL_CURRENT, 100, at(ms)), None, "fed every 90 ms");
        }
        v.watch(at(870));
        assert_eq!(v.get(&mx64::BUS_WATCHDOG), 5, "exactly 100 ms: not yet");
        v.watch(at(871));
        assert_eq!(v.get(&mx64::BUS_WATCHDOG), 0xFF, "fired: reads -1");
        assert_eq!(write_at(&mut v, &mx64::GOAL_POSITION, 0, at(880)), Some(StatusError::Access));
        assert_eq!(write_at(&mut v, &mx64::GOAL_CURRENT, 50, at(881)), Some(StatusError::Access));
        assert_eq!(v.get(&mx64::GOAL_CURRENT), 100, "a refused goal changes nothing");
        assert_eq!(write_at(&mut v, &mx64::TORQUE_ENABLE, 0, at(882)), None, "torque can still go off");
        assert_eq!(write_at(&mut v, &mx64::BUS_WATCHDOG, 0, at(883)), None, "0 clears it");
        assert_eq!(write_at(&mut v, &mx64::GOAL_CURRENT, 50, at(884)), None);
    }

    #[test]
    fn eeprom_is_locked_while_torque_is_on() {
        let mut v = servo();
        assert_eq!(error_of(write(&mut v, &mx64::OPERATING_MODE, 5)), None);
        assert_eq!(error_of(write(&mut v, &mx64::TORQUE_ENABLE, 1)), None);
        assert_eq!(error_of(write(&mut v, &mx64::OPERATING_MODE, 3)), Some(StatusError::Access));
        assert_eq!(read(&mut v, &mx64::OPERATING_MODE), 5, "a refused write changes nothing");
    }

    #[test]
    fn range_limit_and_access_errors() {
        let mut v = servo();
        assert_eq!(error_of(write(&mut v, &mx64::ID, 253)), Some(StatusError::DataRange));
        assert_eq!(error_of(write(&mut v, &mx64::OPERATING_MODE, 2)), Some(StatusError::DataRange));
        assert_eq!(error_of(write(&mut v, &mx64::CURRENT_LIMIT, 600)), None);
        assert_eq!(error_of(write(&mut v, &mx64::GOAL_CURRENT, 601)), Some(StatusError::DataLimit));
        assert_eq!(error_of(write(&mut v, &mx64::PRESENT_POSITION, 0)), Some(StatusError::Access));
    }

    #[test]
    fn mode_5_closes_on_the_object_with_current_capped_by_goal_current() {
        let mut v = servo();
        write(&mut v, &mx64::OPERATING_MODE, 5);
        write(&mut v, &mx64::TORQUE_ENABLE, 1);
        write(&mut v, &mx64::GOAL_CURRENT, mx64::current_to_raw(crate::units::Milliamps(500)));
        write(&mut v, &mx64::GOAL_POSITION, TendonRange::default().closed);
        std::thread::sleep(std::time::Duration::from_millis(700));
        let current = mx64::current_from_raw(read(&mut v, &mx64::PRESENT_CURRENT));
        assert!((450..=510).contains(&current.0), "stalled on the object at the goal current: {current}");
        let position = read(&mut v, &mx64::PRESENT_POSITION);
        assert!(position < TendonRange::default().closed, "stopped by the object before the goal");
        assert_eq!(read(&mut v, &mx64::MOVING), 1, "still pushing towards the goal");
    }

    #[test]
    fn overload_shuts_torque_off_until_reboot() {
        let mut v = servo();
        write(&mut v, &mx64::TORQUE_ENABLE, 1);
        v.sim.apply(&crate::sim::SimCommand::SetFaults(crate::sim::SimFaults {
            servo_overload: true,
            ..Default::default()
        }));
        let r = v.handle(&Packet::instruction(1, inst::PING, vec![]), Instant::now()).unwrap();
        assert_eq!(r.error.unwrap() & StatusError::ALERT_BIT, StatusError::ALERT_BIT, "alert bit set");
        assert_eq!(read(&mut v, &mx64::TORQUE_ENABLE), 0);
        assert_eq!(read(&mut v, &mx64::HARDWARE_ERROR_STATUS) as u8, hw_error::OVERLOAD);
        assert_eq!(error_of(write(&mut v, &mx64::TORQUE_ENABLE, 1)), Some(StatusError::ResultFail));
        v.sim.apply(&crate::sim::SimCommand::SetFaults(crate::sim::SimFaults::default()));
        v.handle(&Packet::instruction(1, inst::REBOOT, vec![]), Instant::now()).unwrap();
        assert_eq!(read(&mut v, &mx64::HARDWARE_ERROR_STATUS), 0);
        assert_eq!(error_of(write(&mut v, &mx64::TORQUE_ENABLE, 1)), None);
    }

    #[test]
    fn sync_read_and_write() {
        let mut v = servo();
        let mut params = mx64::GOAL_CURRENT.addr.to_le_bytes().to_vec();
        params.extend(2u16.to_le_bytes());
        params.extend([2, 0x10, 0x00, 1, 0x20, 0x00]);
        assert!(v.handle(&Packet::instruction(BROADCAST_ID, inst::SYNC_WRITE, params), Instant::now()).is_none());
        assert_eq!(read(&mut v, &mx64::GOAL_CURRENT), 0x20, "only this ID's slice applies");
        let mut params = mx64::STATUS_BLOCK_START.to_le_bytes().to_vec();
        params.extend(mx64::STATUS_BLOCK_LEN.to_le_bytes());
        params.extend([3, 1]);
        let r = v.handle(&Packet::instruction(BROADCAST_ID, inst::SYNC_READ, params), Instant::now()).unwrap();
        assert_eq!(r.params.len(), mx64::STATUS_BLOCK_LEN as usize);
    }
}
