//! The model of one differential-drive base (model.md §3, eq. 1–2).
//!
//! ```text
//! ẋ = ρ v cos θ      v̇ = (u_v − σ3 v) / σ1
//! ẏ = ρ v sin θ      ω̇ = (u_ω − σ4 ω) / σ2
//! θ̇ = ρ ω
//! ```
//!
//! The base's internal velocity loop is folded into σ1..σ4; ρ ∈ (0, 1] is the drive-train
//! efficiency. Odometry reports v and ω (what the wheels turn); the pose is the truth,
//! so a loss of efficiency shows only through position feedback.

use shared_types::geometry::wrap_angle;

/// Parameters of one base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseParams {
    /// σ1 (s), σ2 (s), σ3, σ4.
    pub sigma: [f64; 4],
    /// Linear command limit, m/s.
    pub v_max: f64,
    /// Angular command limit, rad/s.
    pub w_max: f64,
    /// Drive-train efficiency ρ.
    pub efficiency: f64,
}

/// The state of one base: pose and body velocities.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseState {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// θ, rad.
    pub theta: f64,
    /// v, m/s.
    pub v: f64,
    /// ω, rad/s.
    pub omega: f64,
}

/// What the base's limits did to a command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Clamped {
    /// Applied u_v, m/s.
    pub u_v: f64,
    /// Applied u_ω, rad/s.
    pub u_w: f64,
    /// |u_v| exceeded v_max.
    pub limited_v: bool,
    /// |u_ω| exceeded ω_max.
    pub limited_w: bool,
}

impl BaseParams {
    /// Clamps a command to |u_v| ≤ v_max, |u_ω| ≤ ω_max.
    pub fn clamp(&self, u_v: f64, u_w: f64) -> Clamped {
        Clamped {
            u_v: u_v.clamp(-self.v_max, self.v_max),
            u_w: u_w.clamp(-self.w_max, self.w_max),
            limited_v: u_v.abs() > self.v_max,
            limited_w: u_w.abs() > self.w_max,
        }
    }

    fn rate(&self, s: &BaseState, u_v: f64, u_w: f64) -> BaseState {
        let [s1, s2, s3, s4] = self.sigma;
        let rho = self.efficiency;
        BaseState {
            x: rho * s.v * s.theta.cos(),
            y: rho * s.v * s.theta.sin(),
            theta: rho * s.omega,
            v: (u_v - s3 * s.v) / s1,
            omega: (u_w - s4 * s.omega) / s2,
        }
    }

    /// One classic RK4 step of `dt` with the command held constant (zero-order hold);
    /// the heading of the result is wrapped to (−π, π].
    pub fn step(&self, s: &BaseState, u_v: f64, u_w: f64, dt: f64) -> BaseState {
        let add = |a: &BaseState, k: &BaseState, h: f64| BaseState {
            x: a.x + h * k.x,
            y: a.y + h * k.y,
            theta: a.theta + h * k.theta,
            v: a.v + h * k.v,
            omega: a.omega + h * k.omega,
        };
        let k1 = self.rate(s, u_v, u_w);
        let k2 = self.rate(&add(s, &k1, dt / 2.0), u_v, u_w);
        let k3 = self.rate(&add(s, &k2, dt / 2.0), u_v, u_w);
        let k4 = self.rate(&add(s, &k3, dt), u_v, u_w);
        let comb = |a: f64, b: f64, c: f64, d: f64| (a + 2.0 * b + 2.0 * c + d) * (dt / 6.0);
        BaseState {
            x: s.x + comb(k1.x, k2.x, k3.x, k4.x),
            y: s.y + comb(k1.y, k2.y, k3.y, k4.y),
            theta: wrap_angle(s.theta + comb(k1.theta, k2.theta, k3.theta, k4.theta)),
            v: s.v + comb(k1.v, k2.v, k3.v, k4.v),
            omega: s.omega + comb(k1.omega, k2.omega, k3.omega, k4.omega),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const BASE: BaseParams = BaseParams {
        sigma: [0.24089, 0.2424, 0.99629, 1.0915],
        v_max: 0.7,
        w_max: std::f64::consts::PI,
        efficiency: 1.0,
    };

    #[test]
    fn velocity_settles_at_command_over_sigma3() {
        let mut s = BaseState::default();
        for _ in 0..500 {
            s = BASE.step(&s, 0.1, 0.0, 0.01);
        }
        assert_relative_eq!(s.v, 0.1 / BASE.sigma[2], epsilon = 1e-9);
        assert_relative_eq!(s.y, 0.0);
    }

    #[test]
    fn rk4_matches_the_exact_first_order_response() {
        // v(t) = (u/σ3)(1 − exp(−σ3 t/σ1)) from rest
        let s = BASE.step(&BaseState::default(), 0.5, 0.0, 0.01);
        let tau = BASE.sigma[0] / BASE.sigma[2];
        let exact = 0.5 / BASE.sigma[2] * (1.0 - (-0.01f64 / tau).exp());
        assert_relative_eq!(s.v, exact, epsilon = 1e-9);
    }

    #[test]
    fn efficiency_scales_the_motion_not_the_odometry() {
        let healthy = BaseState {
            v: 0.1,
            ..Default::default()
        };
        let weak = BaseParams {
            efficiency: 0.95,
            ..BASE
        };
        let a = BASE.step(&healthy, BASE.sigma[2] * 0.1, 0.0, 0.01);
        let b = weak.step(&healthy, BASE.sigma[2] * 0.1, 0.0, 0.01);
        assert_relative_eq!(b.x, 0.95 * a.x, epsilon = 1e-12);
        assert_relative_eq!(a.v, b.v);
    }

    #[test]
    fn commands_are_clamped_and_reported() {
        let c = BASE.clamp(2.0, -4.0);
        assert_eq!((c.u_v, c.u_w), (0.7, -std::f64::consts::PI));
        assert!(c.limited_v && c.limited_w);
        let ok = BASE.clamp(0.1, 0.1);
        assert!(!ok.limited_v && !ok.limited_w);
    }

    #[test]
    fn heading_stays_wrapped_while_turning() {
        let mut s = BaseState {
            omega: 3.0,
            ..Default::default()
        };
        for _ in 0..1000 {
            s = BASE.step(&s, 0.0, BASE.sigma[3] * 3.0, 0.01);
            assert!(s.theta > -std::f64::consts::PI && s.theta <= std::f64::consts::PI);
        }
    }
}
