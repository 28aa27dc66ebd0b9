//! L1b — extended consensus (SPEC §7, eq. 22), used as a reference governor.
//!
//! The paper's u_i is a planar velocity that keeps the formation. Here it moves a
//! reference point p_i (started on the slot r_id) that the tracking layer follows:
//!
//! ```text
//! e_i = r_i − r_id
//! u_i = ṙ_id − α (p_i − r_id) − Σ_j g_ij k_ij (e_i − ê_j)
//! p_i ← p_i + dt · u_i
//! ```
//!
//! When robot 2 lags by e_2, its neighbours' points are pulled back by k/(α + k) of the
//! lag, so the group slows together. Anti-windup: while the base limits the robot's
//! linear command the coupling term is frozen at its value from before the clamp.

use shared_types::geometry::{wrap_angle, Vec2};
use std::f64::consts::FRAC_PI_2;

/// Governor gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Governor {
    /// α > 0, restoring gain towards the slot, s⁻¹.
    pub alpha: f64,
    /// k_ij ≥ 0, coupling to every live neighbour, s⁻¹.
    pub k_ij: f64,
}

/// The governor's memory: the reference point and the frozen coupling term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GovernorState {
    /// p_i, the point handed to L2, m.
    pub p: Vec2,
    /// The coupling term Σ g k (e_i − ê_j) last computed while the base was not limiting.
    pub coupling: Vec2,
}

impl GovernorState {
    /// Starts on the slot with no coupling.
    pub fn at(slot: Vec2) -> Self {
        Self {
            p: slot,
            coupling: Vec2::zeros(),
        }
    }
}

impl Governor {
    /// u_i (eq. 22) for own error `e`, the neighbours' reported errors `e_hat` (live links
    /// only), the slot and its rate. `limited`: the base clamped the last linear command,
    /// so the coupling stays frozen.
    pub fn velocity(
        &self,
        state: &mut GovernorState,
        e: &Vec2,
        e_hat: &[Vec2],
        slot: &Vec2,
        slot_rate: &Vec2,
        limited: bool,
    ) -> Vec2 {
        if !limited {
            state.coupling = e_hat
                .iter()
                .fold(Vec2::zeros(), |acc, ej| acc + (e - ej) * self.k_ij);
        }
        slot_rate - (state.p - slot) * self.alpha - state.coupling
    }
}

/// The heading reference θ_r and its rates, from a planar reference velocity (SPEC §7).
///
/// While the slot moves (‖ṙ_id‖ ≥ the hold speed) θ_r is the direction of the line of
/// u_i, oriented within ±90° of the structure's heading, so reversing is allowed;
/// below it θ_r is held, so correction terms alone never steer a stopped robot round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingRef {
    /// θ_r of the previous tick, rad.
    pub theta_prev: f64,
}

/// What L2 is asked to track this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackRef {
    /// Reference heading θ_r, rad.
    pub theta: f64,
    /// Signed reference speed v_r = u · (cos θ_r, sin θ_r), m/s.
    pub v: f64,
    /// ω_r = wrap(θ_r(k) − θ_r(k−1)) / dt, rad/s.
    pub omega: f64,
    /// Whether the slot moves (else θ_r and the kinematic gains are held).
    pub moving: bool,
}

impl HeadingRef {
    /// Starts from the robot's own heading, θ_r(−1) = θ_i(0).
    pub fn new(theta0: f64) -> Self {
        Self { theta_prev: theta0 }
    }

    /// θ_r, v_r, ω_r for reference velocity `u`, slot speed `slot_speed` and the
    /// structure's heading; advances to the next tick.
    pub fn step(
        &mut self,
        u: &Vec2,
        slot_speed: f64,
        heading: f64,
        hold_speed: f64,
        dt: f64,
    ) -> TrackRef {
        let moving = slot_speed >= hold_speed;
        let theta = if moving {
            let t = u.y.atan2(u.x);
            if wrap_angle(t - heading).abs() > FRAC_PI_2 {
                wrap_angle(t + std::f64::consts::PI)
            } else {
                t
            }
        } else {
            self.theta_prev
        };
        let omega = wrap_angle(theta - self.theta_prev) / dt;
        self.theta_prev = theta;
        TrackRef {
            theta,
            v: u.x * theta.cos() + u.y * theta.sin(),
            omega,
            moving,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const G: Governor = Governor {
        alpha: 0.1,
        k_ij: 2.0,
    };

    #[test]
    fn a_laggard_pulls_its_neighbour_back_by_k_over_alpha_plus_k() {
        // neighbour 2 lags 10 cm behind its slot; we track our point p perfectly (e = p − r)
        let mut s = GovernorState::at(Vec2::zeros());
        let slot_rate = Vec2::new(0.1, 0.0);
        let lag = Vec2::new(-0.1, 0.0);
        let dt = 0.01;
        let mut slot = Vec2::zeros();
        for _ in 0..20_000 {
            let e = s.p - slot;
            let u = G.velocity(&mut s, &e, &[lag], &slot, &slot_rate, false);
            s.p += u * dt;
            slot += slot_rate * dt;
        }
        let offset = s.p - slot;
        let share = G.k_ij / (G.alpha + G.k_ij);
        assert_relative_eq!(offset.x, share * lag.x, epsilon = 1e-3);
        assert_relative_eq!(offset.y, 0.0, epsilon = 1e-12);
    }

    #[test]
    fn coupling_is_frozen_while_the_base_limits() {
        let mut s = GovernorState::at(Vec2::zeros());
        let z = Vec2::zeros();
        let before = G.velocity(&mut s, &Vec2::new(0.1, 0.0), &[z], &z, &z, false);
        let frozen = G.velocity(&mut s, &Vec2::new(5.0, 0.0), &[z], &z, &z, true);
        assert_eq!(before, frozen);
        let after = G.velocity(&mut s, &Vec2::new(5.0, 0.0), &[z], &z, &z, false);
        assert_relative_eq!(after.x, -10.0);
    }

    #[test]
    fn heading_follows_u_and_reverses_within_ninety_degrees() {
        let mut h = HeadingRef::new(0.0);
        let fwd = h.step(&Vec2::new(0.1, 0.1), 0.14, 0.0, 0.02, 0.01);
        assert_relative_eq!(fwd.theta, std::f64::consts::FRAC_PI_4);
        assert!(fwd.v > 0.0);
        assert_relative_eq!(fwd.omega, std::f64::consts::FRAC_PI_4 / 0.01);
        // u pointing backwards: same line, reversed speed
        let back = h.step(&Vec2::new(-0.1, -0.1), 0.14, 0.0, 0.02, 0.01);
        assert_relative_eq!(back.theta, std::f64::consts::FRAC_PI_4);
        assert!(back.v < 0.0);
        assert_relative_eq!(back.omega, 0.0);
    }

    #[test]
    fn heading_is_held_at_low_speed() {
        let mut h = HeadingRef::new(0.3);
        let r = h.step(&Vec2::new(0.0, -0.001), 0.001, 0.0, 0.02, 0.01);
        assert!(!r.moving);
        assert_eq!(r.theta, 0.3);
        assert_eq!(r.omega, 0.0);
    }

    #[test]
    fn heading_rate_wraps_across_pi() {
        let mut h = HeadingRef::new(3.13);
        let r = h.step(&Vec2::new(-1.0, -0.01), 1.0, 3.1, 0.02, 0.01);
        assert!(r.omega.abs() < 5.0, "no 2π jump: {}", r.omega);
    }
}
