//! NeuroBip's morphology (`shared/reference/robot.md`) in SI units: the parts as
//! axis-aligned boxes in each body's own frame, their masses, the joint anchors, and
//! the standing pose.
//!
//! robot.md gives every part as a rectangle (two corners, mm, in the body's own
//! frame) with a mass (g); the authors' Box2D world used centimetres, we use metres
//! and kilograms. The five bodies of one robot are the hips (controller plate, base,
//! motor block), two femurs (femur, motor) and two feet (tibia, battery, sole). The
//! two legs lie in the same plane (a side view), which is why no part of a robot
//! collides with another part of it.

/// Servo (MG90-class) stall torque: 1.8 kg·cm = 1.8 · 9.80665 / 100 N·m.
pub const SERVO_TORQUE_NM: f64 = 1.8 * 9.806_65 / 100.0;
/// Servo no-load speed (rad/s): 0.1 s per 60°.
pub const SERVO_SPEED_RAD_S: f64 = 10.47;
/// Joint limits (rad), every joint: ±π/2.
pub const JOINT_LIMIT_RAD: f64 = std::f64::consts::FRAC_PI_2;
/// Friction coefficient of every fixture (robot.md).
pub const FRICTION: f64 = 1.0;
/// Gravity (m/s², downwards).
pub const GRAVITY: f64 = 9.81;

const MM: f64 = 1e-3;
const G: f64 = 1e-3;

/// One rectangular part: corners (mm, body frame) and mass (g), as robot.md gives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    pub name: &'static str,
    pub min_mm: [f64; 2],
    pub max_mm: [f64; 2],
    pub mass_g: f64,
}

impl Part {
    /// Half extents (m).
    pub fn half_extents_m(&self) -> [f64; 2] {
        [
            (self.max_mm[0] - self.min_mm[0]) * MM / 2.0,
            (self.max_mm[1] - self.min_mm[1]) * MM / 2.0,
        ]
    }
    /// Centre (m, body frame).
    pub fn centre_m(&self) -> [f64; 2] {
        [
            (self.max_mm[0] + self.min_mm[0]) * MM / 2.0,
            (self.max_mm[1] + self.min_mm[1]) * MM / 2.0,
        ]
    }
    pub fn mass_kg(&self) -> f64 {
        self.mass_g * G
    }
    /// Area (m²); the 2-D density that gives this part its mass is mass / area.
    pub fn area_m2(&self) -> f64 {
        let [hx, hy] = self.half_extents_m();
        4.0 * hx * hy
    }
}

const fn part(name: &'static str, min_mm: [f64; 2], max_mm: [f64; 2], mass_g: f64) -> Part {
    Part {
        name,
        min_mm,
        max_mm,
        mass_g,
    }
}

/// The hips: controller plate, base, motor block.
pub const HIPS: [Part; 3] = [
    part("controller", [0.0, 38.0], [50.0, 42.0], 10.0),
    part(
        "hips base",
        [0.0, 33.0],
        [50.0, 38.0],
        31.2 - 2.0 * 7.0 * (31.2 / 36.0),
    ),
    part(
        "hips motor",
        [16.5, 0.0],
        [33.5, 33.0],
        13.2 + 7.0 * (31.2 / 36.0),
    ),
];

/// One femur: femur, knee motor.
pub const FEMUR: [Part; 2] = [
    part("femur", [0.0, 33.0], [21.0, 78.8], 13.2 - 8.0 * (13.2 / 14.0)),
    part("femur motor", [2.0, 0.0], [19.0, 33.0], 13.2 + 8.0 * (13.2 / 14.0)),
];

/// One foot: tibia, battery, sole.
pub const FOOT: [Part; 3] = [
    part("tibia", [3.0, 21.0], [24.0, 67.7], 16.2 - 14.0 * (16.2 / 19.0)),
    part("battery", [0.0, 4.0], [44.9, 21.0], 31.2 + 5.0 * (16.2 / 19.0)),
    part("sole", [0.0, 0.0], [45.0, 4.0], 9.0 * (16.2 / 19.0)),
];

/// Hip joint: anchor on the hips ↔ anchor on the femur (mm, body frames).
pub const HIP_ANCHOR_HIPS_MM: [f64; 2] = [25.7, 10.7];
pub const HIP_ANCHOR_FEMUR_MM: [f64; 2] = [10.5, 70.0];
/// Knee joint: anchor on the femur ↔ anchor on the foot.
pub const KNEE_ANCHOR_FEMUR_MM: [f64; 2] = [10.5, 10.7];
pub const KNEE_ANCHOR_FOOT_MM: [f64; 2] = [13.3, 60.2];

pub fn mm(p: [f64; 2]) -> [f64; 2] {
    [p[0] * MM, p[1] * MM]
}

/// Body-frame origins (m) of foot, femur and hips when the robot stands upright with
/// every joint at 0, the soles on the ground (y = 0) and the foot's origin at x = 0.
pub fn standing_origins_m() -> [[f64; 2]; 3] {
    let foot = [0.0, 0.0];
    let knee = [
        foot[0] + KNEE_ANCHOR_FOOT_MM[0] * MM,
        foot[1] + KNEE_ANCHOR_FOOT_MM[1] * MM,
    ];
    let femur = [
        knee[0] - KNEE_ANCHOR_FEMUR_MM[0] * MM,
        knee[1] - KNEE_ANCHOR_FEMUR_MM[1] * MM,
    ];
    let hip = [
        femur[0] + HIP_ANCHOR_FEMUR_MM[0] * MM,
        femur[1] + HIP_ANCHOR_FEMUR_MM[1] * MM,
    ];
    let hips = [
        hip[0] - HIP_ANCHOR_HIPS_MM[0] * MM,
        hip[1] - HIP_ANCHOR_HIPS_MM[1] * MM,
    ];
    [foot, femur, hips]
}

fn parts_mass_kg(parts: &[Part]) -> f64 {
    parts.iter().map(Part::mass_kg).sum()
}

/// Total mass of one robot (kg): hips + 2 femurs + 2 feet.
pub fn total_mass_kg() -> f64 {
    parts_mass_kg(&HIPS) + 2.0 * parts_mass_kg(&FEMUR) + 2.0 * parts_mass_kg(&FOOT)
}

/// Standing height (m): top of the hips' controller plate above the soles.
pub fn standing_height_m() -> f64 {
    let [_, _, hips] = standing_origins_m();
    hips[1] + HIPS.iter().map(|p| p.max_mm[1]).fold(0.0, f64::max) * MM
}

/// Centre of mass of a set of parts (m, body frame).
pub fn centre_of_mass_m(parts: &[Part]) -> [f64; 2] {
    let m = parts_mass_kg(parts);
    let (mut x, mut y) = (0.0, 0.0);
    for p in parts {
        let c = p.centre_m();
        x += p.mass_kg() * c[0];
        y += p.mass_kg() * c[1];
    }
    [x / m, y / m]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mass_and_height_match_robot_md() {
        // robot.md: total ≈ 200 g; the parts add up to 195.9 g.
        let m = total_mass_kg();
        assert!((m - 0.1959).abs() < 0.0005, "total mass {m} kg");
        // About 15 cm standing: 150.8 mm with these anchors.
        let h = standing_height_m();
        assert!((h - 0.1508).abs() < 0.0005, "standing height {h} m");
        // The feet carry the batteries: the robot's centre of mass is low.
        assert!(parts_mass_kg(&FOOT) > parts_mass_kg(&HIPS));
    }

    #[test]
    fn part_masses_are_robot_md_values() {
        let hips: Vec<f64> = HIPS.iter().map(|p| p.mass_g).collect();
        assert!((hips[1] - 19.0667).abs() < 1e-3 && (hips[2] - 19.2667).abs() < 1e-3);
        assert!((FEMUR[0].mass_g - 5.6571).abs() < 1e-3);
        assert!((FOOT[1].mass_g - 35.4632).abs() < 1e-3);
        for p in HIPS.iter().chain(&FEMUR).chain(&FOOT) {
            assert!(p.mass_g > 0.0 && p.area_m2() > 0.0, "{}", p.name);
        }
    }
}
