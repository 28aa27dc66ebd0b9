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
    /// Per neighbour (by robot id − 1): its clock filter.
    samples: Vec<Filter>,
}

/// The NTP clock filter of one neighbour: of its last [`FILTER_SAMPLES`] samples, the one
/// with the least round trip (the newest among equals). Kept as a sliding-window minimum,
/// so a look is one read however many samples the window holds: the candidates — samples
/// that no newer sample beats or equals — oldest first, so their round trips strictly
/// increase and the first is the answer.
#[derive(Debug, Clone, Default)]
struct Filter {
    /// Samples taken so far (the next one's number).
    taken: u64,
    /// The candidates with their numbers, oldest first.
    candidates: VecDeque<(u64, OffsetSample)>,
}

impl Filter {
    fn push(&mut self, sample: OffsetSample) {
        // a sample whose stamps overflow to a non-finite offset or round trip says
        // nothing about the clocks (and a NaN would break the candidates' order)
        if !(sample.offset_s.is_finite() && sample.round_trip_s.is_finite()) {
            return;
        }
        let n = self.taken;
        self.taken += 1;
        while self
            .candidates
            .back()
            .is_some_and(|(_, c)| c.round_trip_s >= sample.round_trip_s)
        {
            self.candidates.pop_back();
        }
        self.candidates.push_back((n, sample));
        // the window: samples n − FILTER_SAMPLES + 1 ..= n
        while self
            .candidates
            .front()
            .is_some_and(|&(m, _)| m + FILTER_SAMPLES as u64 <= n)
        {
            self.candidates.pop_front();
        }
    }

    fn best(&self) -> Option<&OffsetSample> {
        self.candidates.front().map(|(_, s)| s)
    }
}

impl ClockSync {
    /// `enabled` off: τ_i = c_i. `reference`: this robot's clock is the group's.
    pub fn new(enabled: bool, reference: bool, kappa_s: f64, max_robots: usize) -> Self {
        Self {
            enabled,
            reference,
            kappa_s,
            correction_s: 0.0,
            samples: vec![Filter::default(); max_robots],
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
        if let Some(filter) = (from as usize)
            .checked_sub(1)
            .and_then(|j| self.samples.get_mut(j))
        {
            filter.push(sample);
        }
    }

    /// The filtered θ_ij: the sample with the least round trip (the newest among equals).
    pub fn offset_to(&self, j: u32) -> Option<f64> {
        self.samples[j as usize - 1].best().map(|s| s.offset_s)
    }

    /// The consensus step for live neighbours given as (j, a_j); takes effect next tick.
    pub fn step(&mut self, live: impl IntoIterator<Item = (u32, f64)>, dt: f64) {
        if !self.enabled || self.reference {
            return;
        }
        let mut sum = 0.0;
        for (j, a_j) in live {
            if let Some(theta) = self.offset_to(j) {
                sum += theta + a_j - self.correction_s;
            }
        }
        self.correction_s += self.kappa_s * dt * sum;
    }

    /// Forgets a neighbour's samples (it restarted: its clock data start afresh).
    pub fn forget(&mut self, j: u32) {
        self.samples[j as usize - 1] = Filter::default();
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
    fn the_filter_picks_what_a_scan_of_the_last_samples_picks() {
        use rand::{Rng, SeedableRng};
        // few distinct round trips, so that ties (the newest wins) are common
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut filter = Filter::default();
        let mut all = Vec::new();
        for n in 0..2_000 {
            let sample = OffsetSample {
                offset_s: n as f64,
                round_trip_s: f64::from(rng.gen_range(0..6u32)) * 0.01,
            };
            filter.push(sample);
            all.push(sample);
            let window = &all[all.len().saturating_sub(FILTER_SAMPLES)..];
            let mut scan: Option<&OffsetSample> = None;
            for s in window {
                if scan.is_none_or(|b| s.round_trip_s <= b.round_trip_s) {
                    scan = Some(s);
                }
            }
            assert_eq!(filter.best(), scan, "after sample {n}");
        }
    }

    #[test]
    fn a_sample_that_overflowed_is_not_kept() {
        let mut filter = Filter::default();
        let good = OffsetSample {
            offset_s: 0.1,
            round_trip_s: 0.2,
        };
        filter.push(good);
        filter.push(OffsetSample {
            offset_s: f64::NAN,
            round_trip_s: 0.0,
        });
        filter.push(OffsetSample {
            offset_s: 0.0,
            round_trip_s: f64::NEG_INFINITY,
        });
        assert_eq!(filter.best(), Some(&good));
    }

    #[test]
    fn consensus_converges_to_the_reference_clock() {
        // two robots, exact offsets: robot 2 is the reference, robot 1 is 0.3 s behind
        let mut one = ClockSync::new(true, false, 2.0, 2);
        let mut two = ClockSync::new(true, true, 2.0, 2);
        one.samples[1].push(OffsetSample {
            offset_s: 0.3,
            round_trip_s: 0.0,
        });
        two.samples[0].push(OffsetSample {
            offset_s: -0.3,
            round_trip_s: 0.0,
        });
        for _ in 0..1000 {
            let (a1, a2) = (one.correction_s(), two.correction_s());
            one.step([(2, a2)], 0.01);
            two.step([(1, a1)], 0.01);
        }
        assert_relative_eq!(one.correction_s(), 0.3, epsilon = 1e-6);
        assert_eq!(two.correction_s(), 0.0);
    }

    #[test]
    fn disabled_sync_keeps_the_hardware_clock() {
        let mut s = ClockSync::new(false, false, 2.0, 2);
        s.samples[1].push(OffsetSample {
            offset_s: 0.3,
            round_trip_s: 0.0,
        });
        s.step([(2, 0.0)], 0.01);
        assert_eq!(s.tau(5.0), 5.0);
    }
}
