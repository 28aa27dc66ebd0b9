//! Clocks and their synchronization (model.md §8).
//!
//! Robot i's hardware clock reads c_i(t) = (1 + δ_i) t + o_i; its synchronized clock is
//! τ_i = c_i + a_i. From the four stamps of a two-way exchange (t1 = i sends, t2 = j
//! receives, t3 = j sends, t4 = i receives) i estimates the offset of j's clock,
//! θ_ij = ((t2 − t1) + (t3 − t4)) / 2, and the round trip (t4 − t1) − (t3 − t2). Per
//! neighbour it keeps the sample with the least round trip among the last 64 (the NTP
//! clock filter), and an average-consensus step moves a_i towards its neighbours:
//! a_i ← a_i + κ_s dt Σ_j g_ij (θ_ij + a_j − a_i). A `clock_reference` keeps a_i = 0.

use shared_types::messages::Echo;
use std::collections::VecDeque;

/// Samples kept per neighbour for the clock filter.
pub const FILTER_SAMPLES: usize = 64;

/// A robot's free-running hardware clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HardwareClock {
    /// o_i, s.
    pub offset_s: f64,
    /// δ_i, dimensionless (ppm × 1e-6).
    pub drift: f64,
}

impl HardwareClock {
    /// c_i at true time `t`.
    pub fn read(&self, t: f64) -> f64 {
        (1.0 + self.drift) * t + self.offset_s
    }
}

/// One two-way exchange's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetSample {
    /// θ_ij ≈ c_j − c_i, s.
    pub offset_s: f64,
    /// Round trip minus the time j held the message, s.
    pub round_trip_s: f64,
}

/// θ_ij and the round trip from the four stamps.
pub fn offset_from_stamps(t1: f64, t2: f64, t3: f64, t4: f64) -> OffsetSample {
    OffsetSample {
        offset_s: ((t2 - t1) + (t3 - t4)) / 2.0,
        round_trip_s: (t4 - t1) - (t3 - t2),
    }
}

/// The sync state of one robot.
#[derive(Debug, Clone)]
pub struct ClockSync {
    enabled: bool,
    reference: bool,
    kappa_s: f64,
    /// a_i, s.
    correction_s: f64,
    /// Per neighbour (by robot id − 1): the last samples, newest at the back.
    samples: Vec<VecDeque<OffsetSample>>,
}

impl ClockSync {
    /// `enabled` off: τ_i = c_i. `reference`: this robot's clock is the group's.
    pub fn new(enabled: bool, reference: bool, kappa_s: f64, max_robots: usize) -> Self {
        Self {
            enabled,
            reference,
            kappa_s,
            correction_s: 0.0,
            samples: vec![VecDeque::new(); max_robots],
        }
    }

    /// a_i, s.
    pub fn correction_s(&self) -> f64 {
        self.correction_s
    }

    /// τ_i for hardware reading `clock_s`.
    pub fn tau(&self, clock_s: f64) -> f64 {
        clock_s + self.correction_s
    }

    /// Takes the two-way sample of a message from robot `from`, sent at `sent_clock_s`
    /// (c_j, t3) and delivered at `arrival_clock_s` (c_i, t4), that carries `echo`, j's
    /// echo of one of ours (t1, t2).
    pub fn observe(&mut self, from: u32, echo: &Echo, sent_clock_s: f64, arrival_clock_s: f64) {
        let sample = offset_from_stamps(
            echo.sent_clock_s,
            echo.received_clock_s,
            sent_clock_s,
            arrival_clock_s,
        );
        let Some(ring) = (from as usize)
            .checked_sub(1)
            .and_then(|j| self.samples.get_mut(j))
        else {
            return;
        };
        if ring.len() == FILTER_SAMPLES {
            ring.pop_front();
        }
        ring.push_back(sample);
    }

    /// The filtered θ_ij: the sample with the least round trip (the newest among equals).
    pub fn offset_to(&self, j: u32) -> Option<f64> {
        let ring = &self.samples[j as usize - 1];
        let mut best: Option<&OffsetSample> = None;
        for s in ring {
            if best.is_none_or(|b| s.round_trip_s <= b.round_trip_s) {
                best = Some(s);
            }
        }
        best.map(|s| s.offset_s)
    }

    /// The consensus step for live neighbours given as (j, a_j); takes effect next tick.
    pub fn step(&mut self, live: &[(u32, f64)], dt: f64) {
        if !self.enabled || self.reference {
            return;
        }
        let mut sum = 0.0;
        for &(j, a_j) in live {
            if let Some(theta) = self.offset_to(j) {
                sum += theta + a_j - self.correction_s;
            }
        }
        self.correction_s += self.kappa_s * dt * sum;
    }

    /// Forgets a neighbour's samples (it restarted: its clock data start afresh).
    pub fn forget(&mut self, j: u32) {
        self.samples[j as usize - 1].clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// Stamps of one exchange between clocks c_i = t and c_j = t + offset, with the
    /// delays i → j and j → i, j answering `hold` later.
    fn exchange(offset: f64, there: f64, back: f64, hold: f64) -> OffsetSample {
        let t1 = 10.0;
        let t2 = t1 + there + offset;
        let t3 = t2 + hold;
        let t4 = (t3 - offset) + back;
        offset_from_stamps(t1, t2, t3, t4)
    }

    #[test]
    fn offset_is_exact_for_symmetric_delays() {
        let s = exchange(0.3, 0.1, 0.1, 0.02);
        assert_relative_eq!(s.offset_s, 0.3, epsilon = 1e-12);
        assert_relative_eq!(s.round_trip_s, 0.2, epsilon = 1e-12);
    }

    #[test]
    fn offset_is_off_by_at_most_half_the_asymmetry() {
        for (there, back) in [(0.08, 0.12), (0.12, 0.08), (0.01, 0.2), (0.2, 0.0)] {
            let s = exchange(-0.2, there, back, 0.01);
            let half = (there - back).abs() / 2.0;
            assert!(
                (s.offset_s - (-0.2)).abs() <= half + 1e-12,
                "{there} {back}: {s:?}"
            );
            assert_relative_eq!((s.offset_s + 0.2).abs(), half, epsilon = 1e-12);
        }
    }

    #[test]
    fn filter_prefers_the_least_round_trip() {
        let mut sync = ClockSync::new(true, false, 2.0, 4);
        let echo = |sent_clock_s, received_clock_s| Echo {
            sent_clock_s,
            received_clock_s,
        };
        // slow exchange: off by 0.05
        sync.observe(2, &echo(0.0, 0.4), 0.4, 0.1);
        // fast exchange: exact offset 0.25
        sync.observe(2, &echo(1.0, 1.26), 1.26, 1.02);
        assert_relative_eq!(sync.offset_to(2).unwrap(), 0.25, epsilon = 1e-12);
    }

    #[test]
    fn consensus_converges_to_the_reference_clock() {
        // two robots, exact offsets: robot 2 is the reference, robot 1 is 0.3 s behind
        let mut one = ClockSync::new(true, false, 2.0, 2);
        let mut two = ClockSync::new(true, true, 2.0, 2);
        one.samples[1].push_back(OffsetSample {
            offset_s: 0.3,
            round_trip_s: 0.0,
        });
        two.samples[0].push_back(OffsetSample {
            offset_s: -0.3,
            round_trip_s: 0.0,
        });
        for _ in 0..1000 {
            let (a1, a2) = (one.correction_s(), two.correction_s());
            one.step(&[(2, a2)], 0.01);
            two.step(&[(1, a1)], 0.01);
        }
        assert_relative_eq!(one.correction_s(), 0.3, epsilon = 1e-6);
        assert_eq!(two.correction_s(), 0.0);
    }

    #[test]
    fn disabled_sync_keeps_the_hardware_clock() {
        let mut s = ClockSync::new(false, false, 2.0, 2);
        s.samples[1].push_back(OffsetSample {
            offset_s: 0.3,
            round_trip_s: 0.0,
        });
        s.step(&[(2, 0.0)], 0.01);
        assert_eq!(s.tau(5.0), 5.0);
    }
}
