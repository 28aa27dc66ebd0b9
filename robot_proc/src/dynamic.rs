//! L2b — the dynamic (inverse-dynamics) velocity controller (model.md §10, eq. 27–28).
//!
//! ```text
//! ϑ1 = u̇_kv + k_v (u_kv − v)     u_v = σ̂1 ϑ1 + σ̂3 v
//! ϑ2 = u̇_kω + k_ω (u_kω − ω)     u_ω = σ̂2 ϑ2 + σ̂4 ω
//! ```
//!
//! u̇_k is the backward difference over one tick (u_k(−1) = 0). σ̂ is the controller's
//! model of the base (nominal by default); with [`Adaptation`] it learns σ̂ online
//! from the velocity error each tick leaves (model.md §10).

use crate::adaptation::{Adaptation, Regressor};
use crate::kinematic::KinematicDemand;

/// The dynamic controller and its one tick of memory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dynamic {
    /// k_v > 0, s⁻¹.
    pub k_v: f64,
    /// k_ω > 0, s⁻¹.
    pub k_w: f64,
    /// σ̂1 (s), σ̂2 (s), σ̂3, σ̂4.
    pub sigma_hat: [f64; 4],
    /// u_k of the previous tick.
    pub prev: KinematicDemand,
    /// Online adaptation of σ̂; `None` keeps σ̂ fixed.
    pub adaptation: Option<Adaptation>,
}

/// A command for the base.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// u_v, m/s.
    pub v: f64,
    /// u_ω, rad/s.
    pub w: f64,
}

impl Dynamic {
    /// A controller with no history (u_k(−1) = 0).
    pub fn new(k_v: f64, k_w: f64, sigma_hat: [f64; 4]) -> Self {
        Self {
            k_v,
            k_w,
            sigma_hat,
            prev: KinematicDemand::default(),
            adaptation: None,
        }
    }

    /// The same controller learning σ̂ online (model.md §10), from σ̂ as it is now.
    pub fn adapting(mut self, gain: [f64; 4], leak: f64) -> Self {
        self.adaptation = Some(Adaptation {
            gain,
            leak,
            nominal: self.sigma_hat,
        });
        self
    }

    /// The command that makes the base's (v, ω) follow the kinematic demand. With
    /// adaptation on and `learn`, σ̂ then takes one step of the law (it acts from the
    /// next tick's command on).
    pub fn command(
        &mut self,
        uk: KinematicDemand,
        v: f64,
        w: f64,
        dt: f64,
        learn: bool,
    ) -> Command {
        let [s1, s2, s3, s4] = self.sigma_hat;
        let th1 = (uk.v - self.prev.v) / dt + self.k_v * (uk.v - v);
        let th2 = (uk.w - self.prev.w) / dt + self.k_w * (uk.w - w);
        self.prev = uk;
        if let Some(a) = self.adaptation.filter(|_| learn) {
            let y = Regressor {
                theta1: th1,
                theta2: th2,
                v,
                w,
                s_v: uk.v - v,
                s_w: uk.w - w,
            };
            a.step(&mut self.sigma_hat, &y, dt);
        }
        Command {
            v: s1 * th1 + s3 * v,
            w: s2 * th2 + s4 * w,
        }
    }

    /// Feed-forward only (model.md §10): the inverse model of the demand, no measurement.
    pub fn feedforward(&mut self, uk: KinematicDemand, dt: f64) -> Command {
        let [s1, s2, s3, s4] = self.sigma_hat;
        let cmd = Command {
            v: s1 * (uk.v - self.prev.v) / dt + s3 * uk.v,
            w: s2 * (uk.w - self.prev.w) / dt + s4 * uk.w,
        };
        self.prev = uk;
        cmd
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const SIGMA: [f64; 4] = [0.24089, 0.2424, 0.99629, 1.0915];

    /// The plant of model.md §3 for the velocities alone, explicit Euler.
    fn base(v: &mut f64, w: &mut f64, cmd: Command, dt: f64) {
        *v += dt * (cmd.v - SIGMA[2] * *v) / SIGMA[0];
        *w += dt * (cmd.w - SIGMA[3] * *w) / SIGMA[1];
    }

    #[test]
    fn velocities_converge_to_the_demand_with_an_exact_model() {
        let mut d = Dynamic::new(10.0, 10.0, SIGMA);
        let (mut v, mut w) = (0.0, 0.0);
        let demand = KinematicDemand { v: 0.2, w: -0.5 };
        for _ in 0..300 {
            let cmd = d.command(demand, v, w, 0.001, true);
            base(&mut v, &mut w, cmd, 0.001);
        }
        assert_relative_eq!(v, 0.2, epsilon = 1e-3);
        assert_relative_eq!(w, -0.5, epsilon = 1e-3);
    }

    /// A base with 1.5 × the model's σ, explicit Euler, from rest: the velocity error
    /// after `ticks` of a constant demand.
    fn lag_on_a_heavier_base(mut d: Dynamic, ticks: usize, learn: bool) -> (f64, Dynamic) {
        let heavy = SIGMA.map(|s| 1.5 * s);
        let (mut v, mut w) = (0.0, 0.0);
        let demand = KinematicDemand { v: 0.1, w: 0.05 };
        for _ in 0..ticks {
            let cmd = d.command(demand, v, w, 0.01, learn);
            v += 0.01 * (cmd.v - heavy[2] * v) / heavy[0];
            w += 0.01 * (cmd.w - heavy[3] * w) / heavy[1];
        }
        ((demand.v - v).abs() + (demand.w - w).abs(), d)
    }

    #[test]
    fn adaptation_removes_the_lag_a_wrong_model_leaves() {
        let fixed = Dynamic::new(10.0, 10.0, SIGMA);
        let (lag_fixed, _) = lag_on_a_heavier_base(fixed, 3000, true);
        let adaptive = fixed.adapting([0.0, 0.0, 3.0, 3.0], 0.0);
        let (lag_adaptive, learned) = lag_on_a_heavier_base(adaptive, 3000, true);
        assert!(lag_fixed > 1e-3, "{lag_fixed}");
        assert!(
            lag_adaptive < lag_fixed / 10.0,
            "{lag_adaptive} vs {lag_fixed}"
        );
        assert!(
            learned.sigma_hat[2] > SIGMA[2] * 1.3,
            "{:?}",
            learned.sigma_hat
        );
        assert_eq!(learned.sigma_hat[0], SIGMA[0], "Γ1 = 0 keeps σ̂1");
        // not learning (the base clamped the command): σ̂ stays where it is
        let (_, frozen) = lag_on_a_heavier_base(adaptive, 3000, false);
        assert_eq!(frozen.sigma_hat, SIGMA);
    }

    #[test]
    fn steady_state_command_is_the_inverse_model() {
        let mut d = Dynamic::new(10.0, 10.0, SIGMA);
        let demand = KinematicDemand { v: 0.1, w: 0.05 };
        d.command(demand, 0.1, 0.05, 0.01, true);
        let cmd = d.command(demand, 0.1, 0.05, 0.01, true);
        assert_relative_eq!(cmd.v, SIGMA[2] * 0.1);
        assert_relative_eq!(cmd.w, SIGMA[3] * 0.05);
        let mut ff = Dynamic::new(10.0, 10.0, SIGMA);
        let first = ff.feedforward(demand, 0.01);
        assert_relative_eq!(first.v, SIGMA[0] * 10.0 + SIGMA[2] * 0.1);
    }
}
