//! Angles and planar geometry, in the paper's frames (model.md §2).
//!
//! Payloads carry plain `f64`s; these helpers give them nalgebra shapes for the math.

use nalgebra::{Rotation2, Vector2};
use std::f64::consts::PI;

/// A planar position or velocity in the global frame O0, in m or m/s.
pub type Vec2 = Vector2<f64>;

/// Wraps an angle to (−π, π].
pub fn wrap_angle(angle: f64) -> f64 {
    let mut a = angle.rem_euclid(2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    }
    a
}

/// The 2-D rotation R(θ).
pub fn rotation(theta: f64) -> Rotation2<f64> {
    Rotation2::new(theta)
}

/// A virtual-structure state ξ = (x, y, θ), or its rate (ẋ, ẏ, θ̇).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Xi {
    /// x position of the structure's centre, m (or m/s for a rate).
    pub x: f64,
    /// y position of the structure's centre, m (or m/s for a rate).
    pub y: f64,
    /// heading, rad (or rad/s for a rate).
    pub theta: f64,
}

impl Xi {
    /// Builds ξ from its three components.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// The position part (x, y).
    pub fn position(&self) -> Vec2 {
        Vec2::new(self.x, self.y)
    }

    /// `self − other` with the angle difference wrapped to (−π, π].
    pub fn diff(&self, other: &Xi) -> Xi {
        Xi::new(
            self.x - other.x,
            self.y - other.y,
            wrap_angle(self.theta - other.theta),
        )
    }

    /// `self + rhs`, the angle wrapped to (−π, π].
    pub fn add_wrapped(&self, rhs: &Xi) -> Xi {
        Xi::new(
            self.x + rhs.x,
            self.y + rhs.y,
            wrap_angle(self.theta + rhs.theta),
        )
    }

    /// `self + rhs` component by component (for sums of differences and rates).
    pub fn plus(&self, rhs: &Xi) -> Xi {
        Xi::new(self.x + rhs.x, self.y + rhs.y, self.theta + rhs.theta)
    }

    /// Every component scaled by `k`.
    pub fn scale(&self, k: f64) -> Xi {
        Xi::new(self.x * k, self.y * k, self.theta * k)
    }

    /// As the payload array `[x, y, θ]`.
    pub fn to_array(&self) -> [f64; 3] {
        [self.x, self.y, self.theta]
    }

    /// From the payload array `[x, y, θ]`.
    pub fn from_array(a: [f64; 3]) -> Self {
        Xi::new(a[0], a[1], a[2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn wrap_angle_maps_into_half_open_interval() {
        assert_relative_eq!(wrap_angle(PI), PI);
        assert_relative_eq!(wrap_angle(-PI), PI);
        assert_relative_eq!(wrap_angle(3.0 * PI / 2.0), -PI / 2.0, epsilon = 1e-12);
        assert_relative_eq!(wrap_angle(-7.0 * PI / 2.0), PI / 2.0, epsilon = 1e-12);
        assert_relative_eq!(wrap_angle(0.25), 0.25);
    }

    #[test]
    fn xi_difference_wraps_heading() {
        let a = Xi::new(1.0, 2.0, 3.1);
        let b = Xi::new(0.5, 1.0, -3.1);
        let d = a.diff(&b);
        assert_relative_eq!(d.x, 0.5);
        assert_relative_eq!(d.y, 1.0);
        assert_relative_eq!(d.theta, 6.2 - 2.0 * PI, epsilon = 1e-12);
    }

    #[test]
    fn rotation_turns_counter_clockwise() {
        let v = rotation(PI / 2.0) * Vec2::new(1.0, 0.0);
        assert_relative_eq!(v, Vec2::new(0.0, 1.0), epsilon = 1e-12);
    }
}
