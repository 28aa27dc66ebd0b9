//! L1b — extended consensus (model.md §7, eq. 22), used as a reference governor.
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
    /// The reference point never moves faster than this, m/s: 80 % of the base's v_max.
    /// (Beyond the paper, model.md §7: a reference governor that respects the actuator.
    /// It never binds in normal operation — u_i ≈ the slot speed — but after a large
    /// disturbance, a robot that rejoins a metre behind its slot, it keeps p_i where the
    /// base can follow with a margin; at 100 % the chase keeps the base at its limit, the
    /// anti-windup keeps the coupling frozen at its huge first value, and the group runs
    /// away.)
    pub u_max: f64,
}

/// The governor's memory: the reference point and the frozen coupling term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GovernorState {
    /// p_i, the point handed to L2, m.
    pub p: Vec2,
    /// The coupling term Σ g k (e_i − ê_j) last computed while the base was not limiting.
    pub coupling: Vec2,
    /// Driving back to the slot after a restart; the coupling is off until it arrives.
    pub returning: bool,
}

impl GovernorState {
    /// Starts on the slot with no coupling.
    pub fn at(slot: Vec2) -> Self {
        Self {
            p: slot,
            coupling: Vec2::zeros(),
            returning: false,
        }
    }

    /// Starts where a restarted robot stands, to drive back to its slot.
    pub fn returning_from(position: Vec2) -> Self {
        Self {
            p: position,
            coupling: Vec2::zeros(),
            returning: true,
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
        e_hat: impl IntoIterator<Item = Vec2>,
        slot: &Vec2,
        slot_rate: &Vec2,
        limited: bool,
    ) -> Vec2 {
        if !limited {
            state.coupling = e_hat
                .into_iter()
                .fold(Vec2::zeros(), |acc, ej| acc + (e - ej) * self.k_ij);
        }
        let u = slot_rate - (state.p - slot) * self.alpha - state.coupling;
        let speed = u.norm();
        if speed > self.u_max {
            u * (self.u_max / speed)
        } else {
            u
        }
    }
}

/// Back on the slot: the reference point within this of it, m.
pub const RETURNED_POINT_M: f64 = 0.005;
/// Back on the slot: the robot within this of it, m.
pub const RETURNED_ROBOT_M: f64 = 0.02;
/// How fast a returning robot's point closes on its slot, s⁻¹.
pub const RETURN_GAIN: f64 = 1.0;
/// The fastest a returning robot's point closes on its slot, m/s.
pub const RETURN_SPEED_MPS: f64 = 0.25;

impl Governor {
    /// u_i of a robot driving back to its slot after a restart: the slot velocity plus
    /// a bounded pull of p_i onto the slot, no coupling. Ends the return once the point
    /// and the robot are on the slot.
    pub fn returning(
        &self,
        state: &mut GovernorState,
        e: &Vec2,
        slot: &Vec2,
        slot_rate: &Vec2,
    ) -> Vec2 {
        let gap = state.p - slot;
        if gap.norm() < RETURNED_POINT_M && e.norm() < RETURNED_ROBOT_M {
            state.returning = false;
        }
        let mut pull = gap * RETURN_GAIN;
        if pull.norm() > RETURN_SPEED_MPS {
            pull *= RETURN_SPEED_MPS / pull.norm();
        }
        let u = slot_rate - pull;
        let speed = u.norm();
        if speed > self.u_max {
            u * (self.u_max / speed)
        } else {
            u
        }
    }
}

/// The heading reference θ_r and its rates, from a planar reference velocity (model.md §7).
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
        u_max: 0.7,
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
            let u = G.velocity(&mut s, &e, [lag], &slot, &slot_rate, false);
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
        let before = G.velocity(&mut s, &Vec2::new(0.1, 0.0), [z], &z, &z, false);
        let frozen = G.velocity(&mut s, &Vec2::new(0.25, 0.0), [z], &z, &z, true);
        assert_eq!(before, frozen);
        let after = G.velocity(&mut s, &Vec2::new(0.25, 0.0), [z], &z, &z, false);
        assert_relative_eq!(after.x, -0.5);
    }

    #[test]
    fn a_returning_robot_drives_back_to_its_slot_and_then_joins() {
        let mut s = GovernorState::returning_from(Vec2::new(-0.7, 0.0));
        let slot_rate = Vec2::new(0.1, 0.0);
        let mut slot = Vec2::zeros();
        let dt = 0.01;
        let mut k = 0;
        while s.returning {
            let e = s.p - slot; // tracking p perfectly
            let u = G.returning(&mut s, &e, &slot, &slot_rate);
            assert!(u.norm() <= G.u_max + 1e-12);
            s.p += u * dt;
            slot += slot_rate * dt;
            k += 1;
            assert!(k < 2000, "returns within 20 s");
        }
        assert!((s.p - slot).norm() < RETURNED_POINT_M);
        assert!(k < 800, "0.7 m at up to 0.25 m/s: {k} ticks");
    }

    #[test]
    fn the_point_never_outruns_the_base() {
        let mut s = GovernorState::at(Vec2::zeros());
        let far = Vec2::new(-3.0, 0.0);
        let u = G.velocity(
            &mut s,
            &far,
            [Vec2::zeros()],
            &Vec2::zeros(),
            &Vec2::zeros(),
            false,
        );
        assert_relative_eq!(u.norm(), 0.7, epsilon = 1e-12);
        assert!(u.x > 0.0, "towards the slot");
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
