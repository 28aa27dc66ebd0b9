//! Online adaptation of the dynamic controller's model σ̂ (model.md §10, after the
//! paper's ref. [28], the adaptive dynamic compensation of Martins et al.).
//!
//! ```text
//! Y = [[ϑ1, 0, v, 0],          s = (u_kv − v, u_kω − ω)
//!      [0, ϑ2, 0, ω]]
//! σ̂̇_k = Γ_k (Y_k s_k / (Y_k² + m_k²) − λ (σ̂_k − σ̂₀_k))     σ̂_k kept within [0.1, 10] × σ̂₀_k
//! ```
//!
//! ϑ1, ϑ2 are the dynamic controller's own intermediate terms (eq. 27), v, ω the measured
//! velocities, s the velocity error the kinematic demand leaves (s_k is s_v for σ̂1, σ̂3
//! and s_ω for σ̂2, σ̂4); σ̂₀ is the model the controller starts from (the scenario's
//! `sigma_hat`, or σ). The gradient Yᵀ s is *normalised* by each regressor's square, so
//! every robot of a formation learns at the same relative rate whatever its speed, and
//! the leak pulls towards σ̂₀, not towards zero: model.md §10 says why, with the figures.

/// The regressor floors m_k of the normalisation: a tenth of paper-circle's cruise
/// values of ϑ1 (m/s²), ϑ2 (rad/s²), v (m/s) and ω (rad/s) — below them the law is the
/// plain gradient Yᵀ s / m², so it stays finite at rest.
pub const REGRESSOR_FLOOR: [f64; 4] = [0.01, 0.01, 0.01, 0.005];

/// The projection bounds, as factors of the starting model σ̂₀.
pub const PROJECTION: (f64, f64) = (0.1, 10.0);

/// The adaptation law's gains and the model it starts from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adaptation {
    /// Γ, one learning rate per parameter, s⁻¹, ≥ 0 (0 keeps that one fixed).
    pub gain: [f64; 4],
    /// λ ≥ 0, the leak towards σ̂₀: without a regressor σ̂_k − σ̂₀_k decays at Γ_k λ s⁻¹.
    pub leak: f64,
    /// σ̂₀, the model the controller starts from and leaks back to.
    pub nominal: [f64; 4],
}

/// What one tick of the dynamic controller measured, for the law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Regressor {
    /// ϑ1 = u̇_kv + k_v (u_kv − v), m/s².
    pub theta1: f64,
    /// ϑ2 = u̇_kω + k_ω (u_kω − ω), rad/s².
    pub theta2: f64,
    /// Measured v, m/s.
    pub v: f64,
    /// Measured ω, rad/s.
    pub w: f64,
    /// u_kv − v, m/s.
    pub s_v: f64,
    /// u_kω − ω, rad/s.
    pub s_w: f64,
}

impl Adaptation {
    /// σ̂̇_k = Γ_k (Y_k s_k / (Y_k² + m_k²) − λ (σ̂_k − σ̂₀_k)).
    pub fn rate(&self, sigma_hat: &[f64; 4], y: &Regressor) -> [f64; 4] {
        let (ys, ss) = ([y.theta1, y.theta2, y.v, y.w], [y.s_v, y.s_w, y.s_v, y.s_w]);
        std::array::from_fn(|k| {
            let gradient = ys[k] * ss[k] / (ys[k] * ys[k] + REGRESSOR_FLOOR[k].powi(2));
            self.gain[k] * (gradient - self.leak * (sigma_hat[k] - self.nominal[k]))
        })
    }

    /// One explicit step of dt, then the projection onto the bounds.
    pub fn step(&self, sigma_hat: &mut [f64; 4], y: &Regressor, dt: f64) {
        let rate = self.rate(sigma_hat, y);
        for k in 0..4 {
            let next = sigma_hat[k] + dt * rate[k];
            sigma_hat[k] = self.project(k, next);
        }
    }

    /// σ̂_k clamped to [0.1, 10] × σ̂₀_k. A non-finite value (a diverged tick) keeps the
    /// bound it crossed rather than poisoning the model for good: NaN goes to σ̂₀.
    fn project(&self, k: usize, value: f64) -> f64 {
        let (lo, hi) = (
            PROJECTION.0 * self.nominal[k],
            PROJECTION.1 * self.nominal[k],
        );
        if value.is_nan() {
            self.nominal[k]
        } else {
            value.clamp(lo, hi)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const NOMINAL: [f64; 4] = [0.24089, 0.2424, 0.99629, 1.0915];

    fn law(gain: f64, leak: f64) -> Adaptation {
        Adaptation {
            gain: [gain; 4],
            leak,
            nominal: NOMINAL,
        }
    }

    fn regressor(s_v: f64, s_w: f64) -> Regressor {
        Regressor {
            theta1: 0.5,
            theta2: -0.2,
            v: 0.1,
            w: 0.05,
            s_v,
            s_w,
        }
    }

    #[test]
    fn the_rate_is_gamma_times_the_normalised_gradient() {
        let a = law(10.0, 0.0);
        let r = a.rate(&NOMINAL, &regressor(0.01, -0.02));
        let m = REGRESSOR_FLOOR.map(|m| m * m);
        assert_relative_eq!(
            r[0],
            10.0 * 0.5 * 0.01 / (0.25 + m[0]),
            max_relative = 1e-12
        );
        assert_relative_eq!(
            r[1],
            10.0 * -0.2 * -0.02 / (0.04 + m[1]),
            max_relative = 1e-12
        );
        assert_relative_eq!(
            r[2],
            10.0 * 0.1 * 0.01 / (0.01 + m[2]),
            max_relative = 1e-12
        );
        assert_relative_eq!(
            r[3],
            10.0 * 0.05 * -0.02 / (0.0025 + m[3]),
            max_relative = 1e-12
        );
    }

    /// The point of the normalisation: two robots of one formation at different speeds,
    /// both lagging by the same fraction of their speed, learn at the same rate.
    #[test]
    fn robots_at_different_speeds_learn_at_nearly_the_same_rate() {
        let a = law(1.0, 0.0);
        let at = |v: f64| {
            let y = Regressor {
                v,
                s_v: 0.05 * v,
                ..regressor(0.0, 0.0)
            };
            a.rate(&NOMINAL, &y)[2]
        };
        let (inner, outer) = (at(0.075), at(0.125));
        assert!(outer / inner < 1.02, "{inner} against {outer}");
        // the plain gradient Yᵀ s would differ by (0.125 / 0.075)² = 2.8
        assert!(outer > inner);
    }

    #[test]
    fn a_base_that_lags_its_demand_raises_the_gain_estimates() {
        // moving forward and turning left, slower than asked: σ3, σ4 are larger than σ̂
        let a = law(10.0, 0.0);
        let mut s = NOMINAL;
        a.step(&mut s, &regressor(0.01, 0.01), 0.01);
        assert!(s[2] > NOMINAL[2] && s[3] > NOMINAL[3], "{s:?}");
    }

    #[test]
    fn the_leak_pulls_back_to_the_starting_model_not_to_zero() {
        let a = law(1.0, 0.5);
        let mut s = [2.0 * NOMINAL[0], NOMINAL[1], 0.5 * NOMINAL[2], NOMINAL[3]];
        for _ in 0..10_000 {
            a.step(&mut s, &regressor(0.0, 0.0), 0.01);
        }
        for k in 0..4 {
            assert_relative_eq!(s[k], NOMINAL[k], epsilon = 1e-9);
        }
    }

    #[test]
    fn every_estimate_stays_within_its_projection_bounds() {
        let a = law(1e4, 0.0);
        let mut s = NOMINAL;
        for _ in 0..1000 {
            a.step(&mut s, &regressor(1.0, 1.0), 0.01);
        }
        for k in [0, 2, 3] {
            assert_relative_eq!(s[k], 10.0 * NOMINAL[k]);
        }
        // ϑ2 · s_ω < 0 drives σ̂2 down to its floor
        assert_relative_eq!(s[1], 0.1 * NOMINAL[1]);
        a.step(&mut s, &regressor(f64::NAN, 0.0), 0.01);
        assert!(s.iter().all(|x| x.is_finite()), "{s:?}");
    }

    #[test]
    fn no_gain_no_change() {
        let a = law(0.0, 0.3);
        let mut s = NOMINAL;
        a.step(&mut s, &regressor(0.5, 0.5), 0.01);
        assert_eq!(s, NOMINAL);
    }
}
