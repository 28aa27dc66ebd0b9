//! L1a — the group state estimator (model.md §6, eq. 21).
//!
//! Each robot keeps ξ_i, its estimate of the virtual structure, and agrees it with its
//! neighbours by consensus. For a robot that knows the reference (η_i = 1, every robot in
//! the paper) the reading of model.md §6 is
//!
//! ```text
//! ξ̇_i = ξ̇_d(τ_i) − γ [ (ξ_i − ξ_d(τ_i)) + Σ_j g_ij (ξ_i − ξ̂_j) ] / (1 + Σ_j g_ij)
//! ```
//!
//! (the reference rate instead of the neighbours' rates: with delays the paper's form
//! is a neutral delay system that rings or diverges). Robots without the reference are
//! not supported: every robot of a scenario is given the trajectory.
//!
//! Delay compensation compares both estimates at the neighbour's send instant s:
//! ξ̂_j = ξ_j(s) + [ξ_i(τ_i) − ξ_i(s)], with ξ_i(s) read from a short history of the
//! robot's own estimates ([`History`]).

use crate::reference::RefSample;
use shared_types::geometry::Xi;
use std::collections::VecDeque;

/// The estimator's gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimator {
    /// γ > 0, s⁻¹.
    pub gamma: f64,
}

impl Estimator {
    /// ξ̇_i from the current ξ_i, the reference at τ_i and the live neighbours' ξ̂_j.
    pub fn rate(
        &self,
        xi: &Xi,
        reference: &RefSample,
        neighbours: impl IntoIterator<Item = Xi>,
    ) -> Xi {
        let mut pull = xi.diff(&reference.xi);
        let mut n = 0.0;
        for xj in neighbours {
            pull = pull.plus(&xi.diff(&xj));
            n += 1.0;
        }
        reference.xi_dot.plus(&pull.scale(-self.gamma / (1.0 + n)))
    }
}

/// The robot's own estimates of the last ticks, newest first, for delay compensation.
#[derive(Debug, Clone)]
pub struct History {
    ring: VecDeque<Xi>,
    capacity: usize,
}

impl History {
    /// Room for ⌈link_timeout/dt⌉ + 1 ticks, starting with ξ_i(0).
    pub fn new(link_timeout_s: f64, dt_s: f64, xi0: Xi) -> Self {
        let capacity = (link_timeout_s / dt_s).ceil() as usize + 1;
        let mut ring = VecDeque::with_capacity(capacity + 1);
        ring.push_front(xi0);
        Self { ring, capacity }
    }

    /// Records the newest ξ_i (the one the next tick starts from).
    pub fn push(&mut self, xi: Xi) {
        self.ring.push_front(xi);
        self.ring.truncate(self.capacity);
    }

    /// ξ_i `ticks_ago` ticks back (fractional: linear interpolation, angles wrapped);
    /// clamped to the oldest estimate kept.
    pub fn at(&self, ticks_ago: f64) -> Xi {
        let last = (self.ring.len() - 1) as f64;
        let back = ticks_ago.clamp(0.0, last);
        let m = back.floor();
        let frac = back - m;
        let a = self.ring[m as usize];
        if frac == 0.0 {
            return a;
        }
        let b = self.ring[(m as usize + 1).min(self.ring.len() - 1)];
        a.add_wrapped(&b.diff(&a).scale(frac))
    }

    /// ξ̂_j for a neighbour estimate `xj` sent `age_ticks` ago: ξ_j(s) + [ξ_i(now) − ξ_i(s)].
    pub fn compensate(&self, xj: &Xi, age_ticks: f64) -> Xi {
        let now = self.ring[0];
        xj.add_wrapped(&now.diff(&self.at(age_ticks)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn still(at: Xi) -> RefSample {
        RefSample {
            xi: at,
            xi_dot: Xi::default(),
            v: 0.0,
        }
    }

    #[test]
    fn estimate_is_pulled_to_reference_and_neighbours() {
        let e = Estimator { gamma: 2.0 };
        let xi = Xi::new(1.0, 0.0, 0.0);
        let r = still(Xi::new(0.0, 0.0, 0.0));
        // alone: −γ (ξ − ξ_d)
        assert_relative_eq!(e.rate(&xi, &r, []).x, -2.0);
        // with a neighbour that agrees with ξ_i the pull is shared: −γ (1 + 0) / 2
        assert_relative_eq!(e.rate(&xi, &r, [xi]).x, -1.0);
    }

    #[test]
    fn estimate_converges_to_a_moving_reference() {
        let e = Estimator { gamma: 2.0 };
        let mut xi = Xi::new(0.3, -0.2, 0.4);
        let dt = 0.01;
        for k in 0..2000 {
            let t = k as f64 * dt;
            let r = RefSample {
                xi: Xi::new(0.1 * t, 0.0, 0.0),
                xi_dot: Xi::new(0.1, 0.0, 0.0),
                v: 0.1,
            };
            let rate = e.rate(&xi, &r, []);
            xi = xi.add_wrapped(&rate.scale(dt));
        }
        assert_relative_eq!(xi.x, 0.1 * 20.0, epsilon = 1e-3);
        assert_relative_eq!(xi.y, 0.0, epsilon = 1e-6);
        assert_relative_eq!(xi.theta, 0.0, epsilon = 1e-6);
    }

    #[test]
    fn heading_pull_takes_the_short_way_round() {
        let e = Estimator { gamma: 1.0 };
        let xi = Xi::new(0.0, 0.0, 3.1);
        let r = still(Xi::new(0.0, 0.0, -3.1));
        assert!(e.rate(&xi, &r, []).theta > 0.0);
    }

    #[test]
    fn compensation_brings_an_old_estimate_to_now() {
        let mut h = History::new(0.5, 0.01, Xi::new(0.0, 0.0, 0.0));
        for k in 1..=10 {
            h.push(Xi::new(0.001 * k as f64, 0.0, 0.0));
        }
        // a neighbour that agreed with us 3 ticks ago agrees with us now
        let then = h.at(3.0);
        assert_relative_eq!(then.x, 0.007, epsilon = 1e-15);
        let now = h.compensate(&then, 3.0);
        assert_relative_eq!(now.x, 0.010, epsilon = 1e-15);
        assert_relative_eq!(h.at(2.5).x, 0.0075, epsilon = 1e-15);
        // clamped at the oldest entry kept
        assert_relative_eq!(h.at(1e9).x, 0.0, epsilon = 1e-15);
    }
}
