//! Debouncing with hysteresis: a decision turns on after `on_frames` consecutive frames above the
//! on-threshold and off after `off_frames` consecutive frames below the off-threshold.

#[derive(Clone, Debug)]
pub struct Hysteresis {
    on_frames: u32,
    off_frames: u32,
    active: bool,
    run: u32,
}

impl Hysteresis {
    pub fn new(on_frames: u32, off_frames: u32) -> Hysteresis {
        Hysteresis { on_frames, off_frames, active: false, run: 0 }
    }

    pub fn reset(&mut self) {
        self.active = false;
        self.run = 0;
    }

    /// Feeds one frame's comparison results; returns (active, turned_on_now).
    pub fn update(&mut self, above_on: bool, below_off: bool) -> (bool, bool) {
        let towards_change = if self.active { below_off } else { above_on };
        self.run = if towards_change { self.run + 1 } else { 0 };
        let needed = if self.active { self.off_frames } else { self.on_frames };
        if self.run >= needed {
            self.active = !self.active;
            self.run = 0;
            return (self.active, self.active);
        }
        (self.active, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_spike_does_not_fire() {
        let mut h = Hysteresis::new(2, 3);
        assert_eq!(h.update(true, false), (false, false));
        assert_eq!(h.update(false, true), (false, false));
        assert_eq!(h.update(true, false), (false, false));
        assert_eq!(h.update(true, false), (true, true));
        assert_eq!(h.update(true, false), (true, false));
    }

    #[test]
    fn turns_off_only_after_quiet_frames() {
        let mut h = Hysteresis::new(1, 3);
        assert_eq!(h.update(true, false), (true, true));
        assert_eq!(h.update(false, true), (true, false));
        assert_eq!(h.update(false, true), (true, false));
        assert_eq!(h.update(false, false), (true, false), "between thresholds keeps the state");
        assert_eq!(h.update(false, true), (true, false));
        assert_eq!(h.update(false, true), (true, false));
        assert_eq!(h.update(false, true), (false, false));
    }
}
