//! L2a — the kinematic trajectory-tracking controller (model.md §9, eq. 23–26).
//!
//! Errors are desired minus actual (the paper's sign would make the loop unstable):
//!
//! ```text
//! e1 =  cos θ (x_r − x) + sin θ (y_r − y)
//! e2 = −sin θ (x_r − x) + cos θ (y_r − y)
//! e3 = wrap(θ_r − θ)
//! ω_n = √(ω_r² + g v_r²),  k1 = k3 = 2 ζ ω_n,  k2 = g |v_r|
//! u_kv = v_r cos e3 + k1 e1
//! u_kω = ω_r + sign(v_r) k2 e2 + k3 sin e3
//! ```

use crate::consensus::TrackRef;
use shared_types::geometry::{wrap_angle, Vec2};

/// Kinematic gains of model.md §15.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematic {
    /// ζ ∈ (0, 1), damping.
    pub zeta: f64,
    /// g > 0, m⁻².
    pub g: f64,
}

/// The speed-dependent gains of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KinematicGains {
    /// k1 = 2ζω_n, s⁻¹.
    pub k1: f64,
    /// k2 = g|v_r|, m⁻¹ s⁻¹.
    pub k2: f64,
    /// k3 = 2ζω_n, s⁻¹.
    pub k3: f64,
}

/// The kinematic demand (u_kv, u_kω).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KinematicDemand {
    /// u_kv, m/s.
    pub v: f64,
    /// u_kω, rad/s.
    pub w: f64,
}

/// sign with sign(0) = 0.
fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl Kinematic {
    /// k1, k2, k3 for the reference speed and turn rate.
    pub fn gains(&self, track: &TrackRef) -> KinematicGains {
        let wn = (track.omega * track.omega + self.g * track.v * track.v).sqrt();
        KinematicGains {
            k1: 2.0 * self.zeta * wn,
            k2: self.g * track.v.abs(),
            k3: 2.0 * self.zeta * wn,
        }
    }

    /// The demand that drives pose (`position`, `theta`) onto reference point `target`
    /// with heading and rates `track`.
    pub fn demand(
        &self,
        position: &Vec2,
        theta: f64,
        target: &Vec2,
        track: &TrackRef,
        gains: &KinematicGains,
    ) -> KinematicDemand {
        let d = target - position;
        let (s, c) = theta.sin_cos();
        let e1 = c * d.x + s * d.y;
        let e2 = -s * d.x + c * d.y;
        let e3 = wrap_angle(track.theta - theta);
        KinematicDemand {
            v: track.v * e3.cos() + gains.k1 * e1,
            w: track.omega + sign(track.v) * gains.k2 * e2 + gains.k3 * e3.sin(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use std::f64::consts::PI;

    const K: Kinematic = Kinematic {
        zeta: 0.9,
        g: 200.0,
    };

    /// Unicycle that does exactly what it is told.
    fn track(
        mut pos: Vec2,
        mut theta: f64,
        target: impl Fn(f64) -> (Vec2, TrackRef),
        seconds: f64,
    ) -> (Vec2, f64, Vec2) {
        let dt = 0.01;
        let mut goal = pos;
        for k in 0..(seconds / dt) as usize {
            let (p, tr) = target(k as f64 * dt);
            goal = p;
            let g = K.gains(&tr);
            let u = K.demand(&pos, theta, &p, &tr, &g);
            pos += Vec2::new(theta.cos(), theta.sin()) * (u.v * dt);
            theta = wrap_angle(theta + u.w * dt);
        }
        (pos, theta, goal)
    }

    #[test]
    fn converges_onto_a_line() {
        let line = |t: f64| {
            (
                Vec2::new(0.1 * t, 0.0),
                TrackRef {
                    theta: 0.0,
                    v: 0.1,
                    omega: 0.0,
                    moving: true,
                },
            )
        };
        let (pos, theta, goal) = track(Vec2::new(-0.05, 0.1), 0.3, line, 30.0);
        assert_relative_eq!((pos - goal).norm(), 0.0, epsilon = 1e-3);
        assert_relative_eq!(theta, 0.0, epsilon = 1e-2);
    }

    #[test]
    fn converges_onto_a_circle() {
        let circle = |t: f64| {
            let phi = -PI / 2.0 + 0.05 * t;
            (
                Vec2::new(2.0 * phi.cos(), 2.0 + 2.0 * phi.sin()),
                TrackRef {
                    theta: wrap_angle(phi + PI / 2.0),
                    v: 0.1,
                    omega: 0.05,
                    moving: true,
                },
            )
        };
        let (pos, _, goal) = track(Vec2::new(0.0, -0.1), 0.0, circle, 40.0);
        assert_relative_eq!((pos - goal).norm(), 0.0, epsilon = 2e-3);
    }

    #[test]
    fn heading_error_wraps() {
        let tr = TrackRef {
            theta: PI - 0.01,
            v: 0.1,
            omega: 0.0,
            moving: true,
        };
        let g = K.gains(&tr);
        let u = K.demand(&Vec2::zeros(), -PI + 0.01, &Vec2::zeros(), &tr, &g);
        // 0.02 rad to turn clockwise, not 2π − 0.02 anticlockwise
        assert!(u.w < 0.0 && u.w > -1.0, "{}", u.w);
    }

    #[test]
    fn gains_follow_speed_and_turn_rate() {
        let g = K.gains(&TrackRef {
            theta: 0.0,
            v: 0.1,
            omega: 0.0,
            moving: true,
        });
        assert_relative_eq!(g.k1, 2.0 * 0.9 * (200.0f64 * 0.01).sqrt());
        assert_relative_eq!(g.k2, 20.0);
        let standing = K.gains(&TrackRef {
            theta: 0.0,
            v: 0.0,
            omega: 0.0,
            moving: false,
        });
        assert_eq!(standing, KinematicGains::default());
    }
}
