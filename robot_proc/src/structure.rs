//! The virtual structure: where robot i's slot is for a structure state ξ
//! (model.md §5, eq. 15–16).

use shared_types::geometry::{rotation, Vec2, Xi};
use std::f64::consts::FRAC_PI_2;

/// Slot r_id = (x, y) + R(θ) f_i.
pub fn slot(xi: &Xi, f: &Vec2) -> Vec2 {
    xi.position() + rotation(xi.theta) * f
}

/// Slot velocity ṙ_id = (ẋ, ẏ) + θ̇ · R(θ + π/2) f_i.
pub fn slot_rate(xi: &Xi, xi_dot: &Xi, f: &Vec2) -> Vec2 {
    xi_dot.position() + rotation(xi.theta + FRAC_PI_2) * f * xi_dot.theta
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn slot_turns_with_the_structure() {
        let f = Vec2::new(0.0, 0.5);
        let xi = Xi::new(1.0, 2.0, FRAC_PI_2);
        assert_relative_eq!(slot(&xi, &f), Vec2::new(0.5, 2.0), epsilon = 1e-12);
    }

    #[test]
    fn slot_rate_of_a_turning_structure_is_tangential() {
        // turning in place at 1 rad/s: a slot 0.5 m to the left moves backwards at 0.5 m/s
        let f = Vec2::new(0.0, 0.5);
        let xi = Xi::new(0.0, 0.0, 0.0);
        let rate = Xi::new(0.0, 0.0, 1.0);
        assert_relative_eq!(
            slot_rate(&xi, &rate, &f),
            Vec2::new(-0.5, 0.0),
            epsilon = 1e-12
        );
    }
}
