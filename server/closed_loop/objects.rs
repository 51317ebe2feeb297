//! The objects of the closed-loop evaluation: the paper's nine, on which the force policy was
//! tuned, and five it was not tuned on. `docs/evaluation.md` lists where each number comes from;
//! where nobody publishes a figure (friction against the gel, crush limits), the value is an
//! estimate of the right size and is marked so there.

use crate::sim::gel::Indenter;

/// An object as the finger meets it.
#[derive(Clone, Copy, Debug)]
pub struct ObjectSpec {
    pub name: &'static str,
    /// With its usual contents (the cup's water, the can's drink).
    pub mass_g: f64,
    /// Static friction of the gel on its surface.
    pub friction: f64,
    /// Its width where the finger closes on it, mm.
    pub size_mm: f64,
    /// How stiff it is under the fingertip, N/mm; `None`: rigid next to the gel and the hand.
    pub stiffness_n_per_mm: Option<f64>,
    /// The normal force that damages it (dents, bursts, buckles), N.
    pub crush_n: Option<f64>,
    pub indenter: Indenter,
    /// Whether the force policy was tuned on it.
    pub tuned: bool,
}

/// One row of the table below, in its column order.
#[allow(clippy::too_many_arguments)]
const fn object(
    name: &'static str,
    mass_g: f64,
    friction: f64,
    size_mm: f64,
    stiffness_n_per_mm: Option<f64>,
    crush_n: Option<f64>,
    indenter: Indenter,
    tuned: bool,
) -> ObjectSpec {
    ObjectSpec { name, mass_g, friction, size_mm, stiffness_n_per_mm, crush_n, indenter, tuned }
}

use Indenter::{Box as Flat, Cylinder, Sphere, Textured};

pub const OBJECTS: [ObjectSpec; 14] = [
    object("paper cup", 162.0, 0.6, 75.0, Some(2.0), Some(10.0), Cylinder, true),
    object("plastic bottle", 345.0, 0.5, 62.0, Some(6.0), None, Cylinder, true),
    object("ceramic mug", 320.0, 0.7, 82.0, None, None, Cylinder, true),
    object("drink can", 382.0, 0.55, 66.0, Some(8.0), None, Cylinder, true),
    object("tomato", 123.0, 0.8, 62.0, Some(3.0), Some(15.0), Sphere, true),
    object("bread roll", 44.0, 0.9, 85.0, Some(0.4), Some(3.0), Textured, true),
    object("apple", 182.0, 0.7, 76.0, Some(15.0), None, Sphere, true),
    object("tennis ball", 58.0, 0.9, 67.0, Some(4.0), None, Textured, true),
    object("remote control", 120.0, 0.6, 45.0, None, None, Flat, true),
    object("glass tumbler", 250.0, 0.8, 70.0, None, None, Cylinder, false),
    object("banana", 118.0, 0.7, 36.0, Some(2.5), Some(8.0), Cylinder, false),
    object("orange", 140.0, 0.75, 72.0, Some(5.0), Some(20.0), Textured, false),
    object("smartphone", 190.0, 0.8, 72.0, None, None, Flat, false),
    object("kitchen sponge", 15.0, 1.0, 60.0, Some(0.2), None, Flat, false),
];

/// The vessel water is poured into while the finger holds it, and how much it holds at the start.
pub const POUR_VESSEL: &str = "paper cup";
pub const POUR_START_G: f64 = 62.0;

/// The finger's open span: an object this wide is met as soon as the finger moves.
const OPEN_SPAN_MM: f64 = 110.0;
/// Fingertip travel over the whole closure range, mm.
const TRAVEL_MM: f64 = 100.0;

impl ObjectSpec {
    pub fn by_name(name: &str) -> Option<&'static ObjectSpec> {
        OBJECTS.iter().find(|o| o.name == name)
    }

    /// The closure at which the finger meets it, for a placement `offset_mm` from the middle
    /// of the hand (positive: nearer the finger).
    pub fn contact_closure(&self, offset_mm: f64) -> f64 {
        (1.0 - (self.size_mm + offset_mm) / OPEN_SPAN_MM).clamp(0.1, 0.9)
    }

    /// The stiffness of gel, hand and object in series, N per unit closure, given the gel and
    /// hand's own `base`.
    pub fn contact_stiffness(&self, base: f64) -> f64 {
        match self.stiffness_n_per_mm {
            Some(k) => 1.0 / (1.0 / base + 1.0 / (k * TRAVEL_MM)),
            None => base,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_object_can_be_held_under_the_default_cap_without_crushing_it() {
        let cap_n = 1.5 * crate::sim::physics::PhysicsParams::default().kt_n_per_a;
        for o in OBJECTS {
            // With the heaviest disturbance of the evaluation (a quarter of the weight).
            let least = 1.25 * o.mass_g / 1000.0 * crate::sim::physics::G / o.friction;
            assert!(least < cap_n, "{}: needs {least:.1} N of the cap's {cap_n:.1} N", o.name);
            if let Some(crush) = o.crush_n {
                assert!(least * 1.3 < crush, "{}: no grip both holds it and spares it", o.name);
            }
            let x = o.contact_closure(0.0);
            assert!(x > 0.1 && x < 0.9, "{}: met at closure {x}", o.name);
        }
        assert_eq!(OBJECTS.iter().filter(|o| o.tuned).count(), 9, "the paper's nine");
        assert!(OBJECTS.iter().filter(|o| !o.tuned).count() >= 5);
        assert!(ObjectSpec::by_name(POUR_VESSEL).is_some());
    }
}
