//! L0 — the desired trajectory of the virtual structure, ξ_d(t) (SPEC §4, eq. 11–14).
//!
//! Every kind is analytic in t, so ξ_d, ξ̇_d and the curvature are exact. The reference
//! is held at its start pose with zero rate while t ≤ 0 (before the start, and at the
//! start tick itself), and at its end pose with zero rate once the path is driven.

use shared_types::geometry::{wrap_angle, Vec2, Xi};
use shared_types::scenario::{Direction, Trajectory};

/// The reference at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefSample {
    /// ξ_d = (x_d, y_d, θ_d).
    pub xi: Xi,
    /// ξ̇_d = (ẋ_d, ẏ_d, ω_d).
    pub xi_dot: Xi,
    /// Signed speed v_d, m/s (negative when driving backwards).
    pub v: f64,
}

/// A path as position and its first two derivatives at path time t ∈ [0, T].
#[derive(Debug, Clone, PartialEq)]
enum Path {
    Line {
        start: Vec2,
        dir: Vec2,
        speed: f64,
    },
    Circle {
        centre: Vec2,
        radius: f64,
        phi0: f64,
        /// Signed angular rate of the arc, rad/s.
        rate: f64,
    },
}

/// The trajectory generator of one scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    path: Path,
    duration_s: f64,
}

impl Reference {
    /// The generator for a scenario's trajectory.
    pub fn new(trajectory: &Trajectory) -> Self {
        let path = match *trajectory {
            Trajectory::Line {
                start_m,
                heading_deg,
                speed_mps,
                ..
            } => {
                let h = heading_deg.to_radians();
                Path::Line {
                    start: Vec2::new(start_m[0], start_m[1]),
                    dir: Vec2::new(h.cos(), h.sin()),
                    speed: speed_mps,
                }
            }
            Trajectory::Circle {
                centre_m,
                radius_m,
                start_angle_deg,
                speed_mps,
                direction,
                ..
            } => {
                let sign = match direction {
                    Direction::Ccw => 1.0,
                    Direction::Cw => -1.0,
                };
                Path::Circle {
                    centre: Vec2::new(centre_m[0], centre_m[1]),
                    radius: radius_m,
                    phi0: start_angle_deg.to_radians(),
                    rate: sign * speed_mps / radius_m,
                }
            }
        };
        Self {
            path,
            duration_s: trajectory.duration_s(),
        }
    }

    /// How long the path lasts, s.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Position, velocity and acceleration at path time `t` (no clamping).
    fn derivatives(&self, t: f64) -> (Vec2, Vec2, Vec2) {
        match self.path {
            Path::Line { start, dir, speed } => {
                (start + dir * (speed * t), dir * speed, Vec2::zeros())
            }
            Path::Circle {
                centre,
                radius,
                phi0,
                rate,
            } => {
                let phi = phi0 + rate * t;
                let (s, c) = phi.sin_cos();
                (
                    centre + Vec2::new(c, s) * radius,
                    Vec2::new(-s, c) * (radius * rate),
                    Vec2::new(-c, -s) * (radius * rate * rate),
                )
            }
        }
    }

    /// Whether the path is driven backwards (the heading is then opposite the velocity).
    fn backwards(&self) -> bool {
        matches!(self.path, Path::Line { speed, .. } if speed < 0.0)
    }

    /// ξ_d and its rate at reference time `t` (t = τ − t_start, or the virtual time λ).
    pub fn sample(&self, t: f64) -> RefSample {
        let moving = t > 0.0 && t < self.duration_s;
        let at = t.clamp(0.0, self.duration_s);
        let (p, dp, ddp) = self.derivatives(at);
        let back = self.backwards();
        let mut theta = dp.y.atan2(dp.x);
        if back {
            theta = wrap_angle(theta + std::f64::consts::PI);
        }
        if !moving {
            return RefSample {
                xi: Xi::new(p.x, p.y, theta),
                xi_dot: Xi::default(),
                v: 0.0,
            };
        }
        let speed2 = dp.norm_squared();
        let omega = (dp.x * ddp.y - dp.y * ddp.x) / speed2;
        let v = if back { -speed2.sqrt() } else { speed2.sqrt() };
        RefSample {
            xi: Xi::new(p.x, p.y, theta),
            xi_dot: Xi::new(dp.x, dp.y, omega),
            v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use std::f64::consts::PI;

    fn paper_circle() -> Reference {
        Reference::new(&Trajectory::Circle {
            centre_m: [0.0, 2.0],
            radius_m: 2.0,
            start_angle_deg: -90.0,
            sweep_deg: 270.0,
            speed_mps: 0.1,
            direction: Direction::Ccw,
        })
    }

    #[test]
    fn circle_starts_at_the_origin_heading_along_x() {
        let r = paper_circle();
        let s = r.sample(0.0);
        assert_relative_eq!(s.xi.x, 0.0, epsilon = 1e-12);
        assert_relative_eq!(s.xi.y, 0.0, epsilon = 1e-12);
        assert_relative_eq!(s.xi.theta, 0.0, epsilon = 1e-12);
        assert_eq!(s.xi_dot, Xi::default(), "held with zero rate at t = 0");
        assert_relative_eq!(
            r.duration_s(),
            3.0 * PI / 0.1 * 0.5 * 2.0 / 1.0,
            epsilon = 1e-9
        );
    }

    #[test]
    fn circle_rate_is_speed_over_radius() {
        let r = paper_circle();
        let s = r.sample(10.0);
        assert_relative_eq!(s.v, 0.1, epsilon = 1e-12);
        assert_relative_eq!(s.xi_dot.theta, 0.05, epsilon = 1e-12);
        assert_relative_eq!(s.xi.theta, 0.5, epsilon = 1e-12);
        // a quarter turn later the structure heads along +y at (2, 2)
        let q = r.sample(PI / 2.0 / 0.05);
        assert_relative_eq!(q.xi.x, 2.0, epsilon = 1e-9);
        assert_relative_eq!(q.xi.y, 2.0, epsilon = 1e-9);
        assert_relative_eq!(q.xi.theta, PI / 2.0, epsilon = 1e-9);
    }

    #[test]
    fn reference_holds_at_its_end() {
        let r = paper_circle();
        let end = r.sample(r.duration_s());
        let later = r.sample(r.duration_s() + 50.0);
        assert_eq!(end, later);
        assert_eq!(later.xi_dot, Xi::default());
        assert_relative_eq!(later.xi.x, -2.0, epsilon = 1e-9);
        assert_relative_eq!(later.xi.y, 2.0, epsilon = 1e-9);
    }

    #[test]
    fn backwards_line_keeps_its_heading() {
        let r = Reference::new(&Trajectory::Line {
            start_m: [1.0, 1.0],
            heading_deg: 90.0,
            speed_mps: -0.2,
            length_m: 2.0,
        });
        let s = r.sample(1.0);
        assert_relative_eq!(s.xi.theta, PI / 2.0, epsilon = 1e-12);
        assert_relative_eq!(s.v, -0.2, epsilon = 1e-12);
        assert_relative_eq!(s.xi.y, 0.8, epsilon = 1e-12);
        assert_relative_eq!(s.xi_dot.theta, 0.0);
    }
}
