//! L0 — the desired trajectory of the virtual structure, ξ_d(t) (model.md §4, eq. 11–14).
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
    Lemniscate {
        centre: Vec2,
        a: f64,
        phase0: f64,
        rate: f64,
        rot: f64,
    },
    /// Cubic Hermite legs: knot times, points, velocities.
    Spline {
        times: Vec<f64>,
        points: Vec<Vec2>,
        tangents: Vec<Vec2>,
    },
}

/// The Hermite spline through `points` at about `speed`: knots at the cumulative chord
/// length over the speed, Catmull-Rom tangents inside, one-sided ones at the ends (so
/// the path starts and ends at speed, with a defined heading).
fn spline(points: &[[f64; 2]], speed: f64) -> Path {
    let points: Vec<Vec2> = points.iter().map(|p| Vec2::new(p[0], p[1])).collect();
    let mut times = vec![0.0];
    for w in points.windows(2) {
        times.push(times[times.len() - 1] + (w[1] - w[0]).norm() / speed);
    }
    let n = points.len();
    let tangents = (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (points[b] - points[a]) / (times[b] - times[a])
        })
        .collect();
    Path::Spline {
        times,
        points,
        tangents,
    }
}

/// A number with its first two derivatives (forward-mode, second order): enough to
/// differentiate the lemniscate exactly without writing its derivatives by hand.
#[derive(Debug, Clone, Copy)]
struct Jet {
    v: f64,
    d1: f64,
    d2: f64,
}

impl Jet {
    fn var(v: f64) -> Self {
        Self {
            v,
            d1: 1.0,
            d2: 0.0,
        }
    }
    fn constant(v: f64) -> Self {
        Self {
            v,
            d1: 0.0,
            d2: 0.0,
        }
    }
    fn add(self, o: Self) -> Self {
        Self {
            v: self.v + o.v,
            d1: self.d1 + o.d1,
            d2: self.d2 + o.d2,
        }
    }
    fn mul(self, o: Self) -> Self {
        Self {
            v: self.v * o.v,
            d1: self.d1 * o.v + self.v * o.d1,
            d2: self.d2 * o.v + 2.0 * self.d1 * o.d1 + self.v * o.d2,
        }
    }
    fn recip(self) -> Self {
        let r = 1.0 / self.v;
        Self {
            v: r,
            d1: -self.d1 * r * r,
            d2: (2.0 * self.d1 * self.d1 * r - self.d2) * r * r,
        }
    }
    fn sin(self) -> Self {
        let (s, c) = self.v.sin_cos();
        Self {
            v: s,
            d1: c * self.d1,
            d2: c * self.d2 - s * self.d1 * self.d1,
        }
    }
    fn cos(self) -> Self {
        let (s, c) = self.v.sin_cos();
        Self {
            v: c,
            d1: -s * self.d1,
            d2: -s * self.d2 - c * self.d1 * self.d1,
        }
    }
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
            Trajectory::Lemniscate {
                centre_m,
                a_m,
                rate_radps,
                phase0_rad,
                rot_deg,
                ..
            } => Path::Lemniscate {
                centre: Vec2::new(centre_m[0], centre_m[1]),
                a: a_m,
                phase0: phase0_rad,
                rate: rate_radps,
                rot: rot_deg.to_radians(),
            },
            Trajectory::Waypoints {
                ref points_m,
                speed_mps,
            } => spline(points_m, speed_mps),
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
        match &self.path {
            Path::Lemniscate {
                centre,
                a,
                phase0,
                rate,
                rot,
            } => {
                let phi = Jet::var(phase0 + rate * t);
                let (s, c) = (phi.sin(), phi.cos());
                let scale = Jet::constant(1.0)
                    .add(s.mul(s))
                    .recip()
                    .mul(Jet::constant(*a));
                let (x, y) = (c.mul(scale), s.mul(c).mul(scale));
                let r = shared_types::geometry::rotation(*rot);
                // d/dt = rate · d/dφ
                let p = r * Vec2::new(x.v, y.v);
                let dp = r * Vec2::new(x.d1, y.d1) * *rate;
                let ddp = r * Vec2::new(x.d2, y.d2) * (rate * rate);
                return (centre + p, dp, ddp);
            }
            Path::Spline {
                times,
                points,
                tangents,
            } => {
                // the leg that holds t: times[i] ≤ t ≤ times[i + 1]
                let i = times.partition_point(|&k| k <= t).clamp(1, times.len() - 1) - 1;
                let h = times[i + 1] - times[i];
                let u = ((t - times[i]) / h).clamp(0.0, 1.0);
                let (p0, p1, m0, m1) = (
                    points[i],
                    points[i + 1],
                    tangents[i] * h,
                    tangents[i + 1] * h,
                );
                let (u2, u3) = (u * u, u * u * u);
                let p = p0 * (2.0 * u3 - 3.0 * u2 + 1.0)
                    + m0 * (u3 - 2.0 * u2 + u)
                    + p1 * (-2.0 * u3 + 3.0 * u2)
                    + m1 * (u3 - u2);
                let dp = (p0 * (6.0 * u2 - 6.0 * u)
                    + m0 * (3.0 * u2 - 4.0 * u + 1.0)
                    + p1 * (-6.0 * u2 + 6.0 * u)
                    + m1 * (3.0 * u2 - 2.0 * u))
                    / h;
                let ddp = (p0 * (12.0 * u - 6.0)
                    + m0 * (6.0 * u - 4.0)
                    + p1 * (-12.0 * u + 6.0)
                    + m1 * (6.0 * u - 2.0))
                    / (h * h);
                return (p, dp, ddp);
            }
            _ => {}
        }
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
            Path::Lemniscate { .. } | Path::Spline { .. } => unreachable!("handled above"),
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

    fn lemniscate() -> Reference {
        Reference::new(&Trajectory::Lemniscate {
            centre_m: [1.0, -2.0],
            a_m: 6.0,
            rate_radps: 0.025,
            phase0_rad: -PI / 2.0,
            turns: 1.0,
            rot_deg: 30.0,
        })
    }

    /// The analytic rates agree with finite differences of the positions.
    fn assert_rates_are_consistent(r: &Reference, t: f64) {
        let h = 1e-4;
        let (a, b, c) = (r.sample(t - h), r.sample(t), r.sample(t + h));
        let v = (c.xi.position() - a.xi.position()) / (2.0 * h);
        assert_relative_eq!(v, b.xi_dot.position(), epsilon = 1e-6);
        let w = shared_types::geometry::wrap_angle(c.xi.theta - a.xi.theta) / (2.0 * h);
        assert_relative_eq!(w, b.xi_dot.theta, epsilon = 1e-5);
    }

    #[test]
    fn lemniscate_starts_at_its_crossing_and_closes_after_a_turn() {
        let r = lemniscate();
        assert_relative_eq!(r.duration_s(), 2.0 * PI / 0.025, epsilon = 1e-9);
        let start = r.sample(0.0).xi;
        assert_relative_eq!(start.x, 1.0, epsilon = 1e-12);
        assert_relative_eq!(start.y, -2.0, epsilon = 1e-12);
        let end = r.sample(r.duration_s()).xi;
        assert_relative_eq!(end.x, 1.0, epsilon = 1e-9);
        assert_relative_eq!(end.y, -2.0, epsilon = 1e-9);
        // the far tip of a lobe is a away from the crossing
        let tip = r.sample(PI / 2.0 / 0.025).xi;
        assert_relative_eq!(
            (tip.position() - start.position()).norm(),
            6.0,
            epsilon = 1e-9
        );
        for t in [1.0, 20.0, 62.8, 100.0, 125.66, 200.0] {
            assert_rates_are_consistent(&r, t);
        }
    }

    #[test]
    fn waypoints_pass_through_every_point_at_about_the_speed() {
        let r = Reference::new(&Trajectory::Waypoints {
            points_m: vec![[0.0, 0.0], [2.0, 0.0], [3.0, 1.0], [3.0, 3.0]],
            speed_mps: 0.2,
        });
        let legs = [2.0, 2f64.sqrt(), 2.0];
        assert_relative_eq!(
            r.duration_s(),
            legs.iter().sum::<f64>() / 0.2,
            epsilon = 1e-12
        );
        let mut t = 0.0;
        for (p, leg) in [[2.0, 0.0], [3.0, 1.0], [3.0, 3.0]].iter().zip(legs) {
            t += leg / 0.2;
            let at = r.sample(t.min(r.duration_s() - 1e-9)).xi;
            assert_relative_eq!(at.x, p[0], epsilon = 1e-6);
            assert_relative_eq!(at.y, p[1], epsilon = 1e-6);
        }
        for k in 1..100 {
            let s = r.sample(k as f64 * r.duration_s() / 100.0);
            assert!((0.1..0.3).contains(&s.v), "speed {} at {k}", s.v);
        }
        for t in [1.0, 9.0, 12.0, 20.0] {
            assert_rates_are_consistent(&r, t);
        }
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
