//! Finger–object mechanics of the simulator: a tendon-driven finger in current-based position
//! control presses an object against the palm; the object's weight is a tangential load the grip
//! must hold by friction. Pure state and numbers: no rendering, no clocks (time comes in as seconds).
//!
//! Model (quasi-static, integrated at 1 kHz):
//! - the finger moves towards its goal at a bounded speed; past the object surface the gel and the
//!   patient's hand give a linear stiffness, so the normal force settles where it equals the force
//!   the goal current allows (`N = kt · I_goal`) — the stall behaviour of current-based position mode;
//! - after contact the patient lifts: the load ramps to `m·g` over `lift_time_s`;
//! - the contact sticks while `load ≤ μs·N` (Coulomb); above, it slides with viscous resistance at
//!   `v = (load − μ(v)·N) / c`, where friction falls from μs towards μk as the slide speeds up
//!   (`μ(v) = μk + (μs − μk)·e^(−v/v_s)`, Stribeck), until it stops; sliding past
//!   `drop_distance_m` drops the object;
//! - while sticking, the stick region of the contact shrinks with load as in Cattaneo–Mindlin:
//!   `c/a = (1 − load/(μs·N))^(1/3)`.

/// Standard gravity.
pub const G: f64 = 9.81;
/// Integration step.
pub const DT: f64 = 0.001;
/// The sliding speed over which friction falls from static to kinetic, m/s.
pub const STRIBECK_SPEED: f64 = 0.002;

/// Constants of the simulated finger, hand and object.
#[derive(Clone, Debug)]
pub struct PhysicsParams {
    /// Grip force per ampere of motor current at stall (tendon + linkage), N/A.
    pub kt_n_per_a: f64,
    /// Closure at which the finger meets the object.
    pub contact_closure: f64,
    /// Stiffness of gel + hand beyond the surface, N per unit closure.
    pub contact_stiffness: f64,
    /// Free travel speed, closure per second.
    pub free_speed: f64,
    /// Time constant of the position loop.
    pub tau_s: f64,
    /// Current drawn while moving freely, A.
    pub free_current_a: f64,
    /// Viscous resistance while sliding, N·s/m.
    pub slide_damping: f64,
    /// Sliding this far makes the object fall out of the grasp.
    pub drop_distance_m: f64,
    /// Time the patient takes to lift the object after contact.
    pub lift_time_s: f64,
    /// Kinetic over static friction.
    pub kinetic_ratio: f64,
    /// Opening speed when the tendon is slack (torque off).
    pub slack_open_speed: f64,
}

impl Default for PhysicsParams {
    fn default() -> Self {
        PhysicsParams {
            kt_n_per_a: 8.0,
            contact_closure: 0.55,
            contact_stiffness: 400.0,
            free_speed: 1.6,
            tau_s: 0.02,
            free_current_a: 0.03,
            slide_damping: 50.0,
            drop_distance_m: 0.03,
            lift_time_s: 0.6,
            kinetic_ratio: 0.8,
            slack_open_speed: 2.0,
        }
    }
}

/// The held object.
#[derive(Clone, Debug)]
pub struct Object {
    pub mass_kg: f64,
    pub friction: f64,
    /// When the current grasp's contact began (lift start).
    pub contact_since: Option<f64>,
    pub slipping: bool,
    pub slip_speed: f64,
    /// How far the object has slid in this grasp.
    pub slip_disp_m: f64,
    pub dropped: bool,
    /// An extra tangential load on the contact, N: the patient's arm jerking, a knock.
    pub disturbance_n: f64,
    /// When the current gross slip began (cleared when it stops), s.
    pub slip_since: Option<f64>,
    /// The highest normal force and tangential load since the contact began, N.
    pub peak_normal_n: f64,
    pub peak_load_n: f64,
}

/// The MX-64's heating, as two thermal nodes: copper losses `I²·R` heat the winding, which
/// passes heat to the servo's housing, which passes it to the air. The servo's Present
/// Temperature (and its 80 °C shutdown) is the housing's, where its sensor sits.
///
/// `R` is 12 V over the 4.1 A stall current the ROBOTIS e-Manual gives for the MX-64 at 12 V.
/// ROBOTIS publishes no thermal data for the servo; the resistances and capacities are those
/// of a coreless motor of its size (a 25 mm maxon class: about 4 K/W winding to housing, 20 s
/// winding time constant) inside a small closed case (9 K/W to still air, a capacity that gives
/// about nine minutes). `docs/simulator.md` has what that gives at the currents the finger uses.
pub mod thermal {
    /// Ambient air, °C.
    pub const AMBIENT_C: f64 = 30.0;
    /// Motor terminal resistance, Ω (12 V / 4.1 A stall current).
    pub const RESISTANCE_OHM: f64 = 12.0 / 4.1;
    /// Winding to housing, K/W, and the winding's heat capacity, J/K (20 s with 4 K/W).
    pub const WINDING_K_PER_W: f64 = 4.0;
    pub const WINDING_J_PER_K: f64 = 5.0;
    /// Housing to air, K/W, and the housing's heat capacity, J/K (540 s with 9 K/W).
    pub const HOUSING_K_PER_W: f64 = 9.0;
    pub const HOUSING_J_PER_K: f64 = 60.0;
}

/// The finger's motor and tendon.
#[derive(Clone, Debug, Default)]
pub struct Finger {
    pub closure: f64,
    pub goal_closure: f64,
    pub goal_current_a: f64,
    pub torque: bool,
    /// The servo's temperature as it reads it (the housing), °C.
    pub temperature_c: f64,
    /// The motor winding's, °C.
    pub winding_c: f64,
    /// When Goal Current was last written, s.
    pub goal_current_at: f64,
}

impl Finger {
    /// `dt` seconds at motor current `i` amperes.
    pub fn heat(&mut self, i: f64, dt: f64) {
        use thermal::*;
        let to_housing = (self.winding_c - self.temperature_c) / WINDING_K_PER_W;
        let to_air = (self.temperature_c - AMBIENT_C) / HOUSING_K_PER_W;
        self.winding_c += dt * (i * i * RESISTANCE_OHM - to_housing) / WINDING_J_PER_K;
        self.temperature_c += dt * (to_housing - to_air) / HOUSING_J_PER_K;
    }
}

/// What the gel sees at an instant: the input of the tactile renderer and the ground truth.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContactState {
    pub normal_n: f64,
    /// Tangential force carried by the contact (along the gel's +y, gravity).
    pub shear_n: f64,
    /// Radius of the stick region over the contact radius (1 = all stuck, 0 = gross slip).
    pub stick_ratio: f64,
    pub slipping: bool,
    pub slip_disp_m: f64,
}

/// The whole mechanical state, advanced in fixed steps.
#[derive(Clone, Debug)]
pub struct World {
    pub params: PhysicsParams,
    pub finger: Finger,
    pub object: Object,
    /// Simulated time, seconds.
    pub t: f64,
}

impl World {
    pub fn new(mass_kg: f64, friction: f64) -> World {
        World {
            params: PhysicsParams::default(),
            finger: Finger { temperature_c: thermal::AMBIENT_C, winding_c: thermal::AMBIENT_C, ..Finger::default() },
            object: Object {
                mass_kg,
                friction,
                contact_since: None,
                slipping: false,
                slip_speed: 0.0,
                slip_disp_m: 0.0,
                dropped: false,
                disturbance_n: 0.0,
                slip_since: None,
                peak_normal_n: 0.0,
                peak_load_n: 0.0,
            },
            t: 0.0,
        }
    }

    /// Integrates up to time `t` (seconds); earlier times are ignored.
    pub fn advance_to(&mut self, t: f64) {
        while self.t + DT <= t {
            self.step();
        }
    }

    fn surface(&self) -> Option<f64> {
        (!self.object.dropped).then_some(self.params.contact_closure)
    }

    /// Normal force at the gel, N.
    pub fn normal_force(&self) -> f64 {
        match self.surface() {
            Some(xc) => (self.finger.closure - xc).max(0.0) * self.params.contact_stiffness,
            None => 0.0,
        }
    }

    /// Tangential load the patient's lift puts on the contact, N.
    pub fn load(&self) -> f64 {
        match self.object.contact_since {
            Some(t0) => {
                self.object.mass_kg * G * ((self.t - t0) / self.params.lift_time_s).min(1.0) + self.object.disturbance_n
            }
            None => 0.0,
        }
    }

    /// Motor current, A (before sensor noise).
    pub fn present_current(&self) -> f64 {
        if !self.finger.torque {
            return 0.0;
        }
        let n = self.normal_force();
        if n > 0.0 {
            n / self.params.kt_n_per_a
        } else if (self.finger.goal_closure - self.finger.closure).abs() > 0.005 {
            self.params.free_current_a
        } else {
            0.005
        }
    }

    pub fn contact(&self) -> ContactState {
        let n = self.normal_force();
        if n <= 0.0 {
            return ContactState::default();
        }
        let o = &self.object;
        let load = self.load();
        let (shear, stick) = if o.slipping {
            (o.friction * self.params.kinetic_ratio * n, 0.0)
        } else {
            (load, (1.0 - (load / (o.friction * n)).min(1.0)).cbrt())
        };
        ContactState {
            normal_n: n,
            shear_n: shear,
            stick_ratio: stick,
            slipping: o.slipping,
            slip_disp_m: o.slip_disp_m,
        }
    }

    fn step(&mut self) {
        let p = self.params.clone();
        self.t += DT;
        let f = &mut self.finger;
        if f.torque {
            let force_limit = p.kt_n_per_a * f.goal_current_a.max(0.0);
            let x_eq = match (!self.object.dropped).then_some(p.contact_closure) {
                Some(xc) if f.goal_closure > xc => f.goal_closure.min(xc + force_limit / p.contact_stiffness),
                _ => f.goal_closure,
            };
            let v = ((x_eq - f.closure) / p.tau_s).clamp(-p.free_speed, p.free_speed);
            f.closure = (f.closure + v * DT).clamp(0.0, 1.0);
        } else {
            f.closure = (f.closure - p.slack_open_speed * DT).max(0.0);
        }
        let i = self.present_current();
        self.finger.heat(i, DT);

        let n = self.normal_force();
        if n > 0.0 && !self.object.dropped {
            if self.object.contact_since.is_none() {
                self.object.contact_since = Some(self.t);
                self.object.slip_disp_m = 0.0;
                self.object.peak_normal_n = 0.0;
                self.object.peak_load_n = 0.0;
            }
            let (load, t) = (self.load(), self.t);
            let o = &mut self.object;
            o.peak_normal_n = o.peak_normal_n.max(n);
            o.peak_load_n = o.peak_load_n.max(load);
            let kinetic = o.friction * p.kinetic_ratio * n;
            if !o.slipping && load > o.friction * n {
                o.slipping = true;
                o.slip_since = Some(t);
            }
            if o.slipping {
                // Friction falls from static to kinetic as the slide speeds up (Stribeck), so a
                // creep under μs·N stops instead of going on for ever.
                let weakening = (-o.slip_speed / STRIBECK_SPEED).exp();
                let friction = kinetic + (o.friction * n - kinetic) * weakening;
                o.slip_speed = (load - friction) / p.slide_damping;
                if o.slip_speed <= 0.0 {
                    o.slipping = false;
                    o.slip_speed = 0.0;
                    o.slip_since = None;
                }
            }
            o.slip_disp_m += o.slip_speed * DT;
            if o.slip_disp_m > p.drop_distance_m {
                o.dropped = true;
                o.slipping = false;
                o.slip_speed = 0.0;
                o.slip_since = None;
            }
        } else {
            let o = &mut self.object;
            o.contact_since = None;
            o.slipping = false;
            o.slip_speed = 0.0;
            o.slip_since = None;
        }
        // Once the finger is open again the therapist puts a dropped object back in the hand.
        if self.finger.closure < 0.05 && self.object.dropped {
            self.object.dropped = false;
            self.object.slip_disp_m = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Closes the finger with `current_a` on a `mass_kg` object and lets it settle for `secs`.
    fn grasp(mass_kg: f64, friction: f64, current_a: f64, secs: f64) -> World {
        let mut w = World::new(mass_kg, friction);
        w.finger.torque = true;
        w.finger.goal_closure = 1.0;
        w.finger.goal_current_a = current_a;
        w.advance_to(secs);
        w
    }

    /// Minutes of holding at `amps`, until the servo reads `limit_c`; `None` within an hour.
    fn minutes_to(amps: f64, limit_c: f64) -> Option<f64> {
        let mut f = Finger { temperature_c: thermal::AMBIENT_C, winding_c: thermal::AMBIENT_C, ..Finger::default() };
        (1..=3600 * 10)
            .find(|_| {
                f.heat(amps, 0.1);
                f.temperature_c >= limit_c
            })
            .map(|steps| steps as f64 * 0.1 / 60.0)
    }

    #[test]
    fn a_grip_at_the_default_cap_holds_for_minutes_before_the_servo_overheats() {
        let mut f = Finger { temperature_c: thermal::AMBIENT_C, winding_c: thermal::AMBIENT_C, ..Finger::default() };
        for _ in 0..200 {
            f.heat(1.5, 0.1);
        }
        assert!(f.temperature_c < 35.0, "20 s at 1.5 A: {:.1} °C", f.temperature_c);
        assert!(f.winding_c > f.temperature_c + 5.0, "the winding warms first: {:.1} °C", f.winding_c);
        let at_cap = minutes_to(1.5, 80.0).expect("held on and on, 1.5 A overheats the servo");
        assert!((10.0..30.0).contains(&at_cap), "1.5 A reaches 80 °C after {at_cap:.1} min");
        assert_eq!(minutes_to(1.2, 80.0), None, "1.2 A never does");
        let stall = minutes_to(4.1, 80.0).unwrap();
        assert!(stall < at_cap / 5.0, "the stall current overheats it far sooner: {stall:.1} min");
    }

    #[test]
    fn stall_force_follows_goal_current() {
        let w = grasp(0.2, 0.6, 0.5, 1.0);
        let n = w.normal_force();
        assert!((n - 4.0).abs() < 0.05, "N = {n}");
        assert!((w.present_current() - 0.5).abs() < 0.01);
    }

    #[test]
    fn no_slip_while_load_below_mu_n() {
        // 200 g, μ 0.6, 4 N grip: capacity 2.4 N > 1.96 N load.
        let w = grasp(0.2, 0.6, 0.5, 2.0);
        assert!(!w.object.slipping && w.object.slip_disp_m == 0.0);
        let c = w.contact();
        assert!(c.stick_ratio > 0.0 && c.stick_ratio < 1.0, "partial stick: {c:?}");
    }

    #[test]
    fn too_little_grip_slides_and_drops() {
        let w = grasp(0.5, 0.6, 0.5, 3.0);
        assert!(w.object.dropped, "{:?}", w.object);
        assert_eq!(w.normal_force(), 0.0);
    }

    #[test]
    fn stick_region_shrinks_as_load_rises() {
        let mut w = World::new(0.2, 0.6);
        w.finger.torque = true;
        w.finger.goal_closure = 1.0;
        w.finger.goal_current_a = 0.5;
        let mut last = 1.0;
        for k in 1..=60 {
            w.advance_to(0.3 + k as f64 * 0.01);
            let c = w.contact();
            if c.normal_n > 3.9 {
                assert!(c.stick_ratio <= last + 1e-9, "stick ratio grew at step {k}");
                last = c.stick_ratio;
            }
        }
        assert!(last < 0.7);
    }

    #[test]
    fn raising_current_stops_a_slide() {
        let mut w = grasp(0.35, 0.6, 0.5, 0.8);
        w.advance_to(1.2);
        assert!(w.object.slipping, "3.4 N load on 2.4 N capacity must slide");
        w.finger.goal_current_a = 0.9;
        w.advance_to(1.5);
        assert!(!w.object.slipping && !w.object.dropped, "{:?}", w.object);
    }
}
