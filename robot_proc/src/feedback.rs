//! Formation feedback (beyond the paper; model.md §7): the whole structure slows down
//! when any robot cannot keep up.
//!
//! Each robot runs a virtual time λ_i and evaluates the reference at λ_i instead of
//! τ_i − t_start. Once started,
//!
//! ```text
//! λ̇_i = s_i + γ Σ_j (λ_j + Δt_ij λ̇_j − λ_i) / (1 + n_i),   s_i = 1 / (1 + κ E_i)
//! ```
//!
//! over the live, started neighbours (n_i of them). E_i is the largest entry of robot
//! i's error table: the newest (stamp, ‖e_q‖) of every robot q, its own entry refreshed
//! every tick and the others merged from the neighbours' tables by newest stamp, so the
//! information crosses several hops; entries older than the link timeout are ignored.

use crate::links::Delivered;
use shared_types::messages::{ErrorEntry, PeerEntry, STARTED};

/// The virtual time of one robot and its error table.
#[derive(Debug, Clone)]
pub struct FormationFeedback {
    /// κ, m⁻¹ (> 0).
    kappa: f64,
    /// γ, the consensus gain on λ (the estimator's), s⁻¹.
    gamma: f64,
    /// Entries older than this are ignored, s.
    timeout_s: f64,
    /// Per robot q (index q − 1) of the group: its newest entry, if any is known.
    table: Vec<Option<ErrorEntry>>,
    /// λ_i, s.
    pub lambda: f64,
}

impl FormationFeedback {
    /// Off until started: λ_i = 0. The table has room for robots 1..=`robots` (the
    /// group's largest id).
    pub fn new(kappa: f64, gamma: f64, timeout_s: f64, robots: usize) -> Self {
        Self {
            kappa,
            gamma,
            timeout_s,
            table: vec![None; robots],
            lambda: 0.0,
        }
    }

    /// Merges a neighbour's table, entry by entry, keeping the newer stamp; an entry
    /// about a robot the group does not have is ignored.
    pub fn merge(&mut self, errors: &[PeerEntry]) {
        for theirs in errors {
            let Some(mine) = (theirs.robot as usize)
                .checked_sub(1)
                .and_then(|q| self.table.get_mut(q))
            else {
                continue;
            };
            let theirs = theirs.as_error();
            if mine.is_none_or(|m| theirs.stamp_s > m.stamp_s) {
                *mine = Some(theirs);
            }
        }
    }

    /// Refreshes the robot's own entry.
    pub fn refresh_own(&mut self, me: u32, tau_s: f64, error_m: f64) {
        if let Some(own) = (me as usize)
            .checked_sub(1)
            .and_then(|i| self.table.get_mut(i))
        {
            *own = Some(ErrorEntry {
                stamp_s: tau_s,
                error_m,
            });
        }
    }

    /// The table's entries, in robot order, for the peer message.
    pub fn entries(&self) -> impl Iterator<Item = PeerEntry> + '_ {
        self.table
            .iter()
            .zip(1..)
            .filter_map(|(e, q)| e.map(|e| PeerEntry::error(q, e)))
    }

    /// E_i: the largest error of the group known at τ_i.
    pub fn largest_error(&self, tau_s: f64) -> f64 {
        self.table
            .iter()
            .flatten()
            .filter(|e| tau_s - e.stamp_s <= self.timeout_s)
            .map(|e| e.error_m)
            .fold(0.0, f64::max)
    }

    /// λ̇_i at τ_i, given the live neighbours' newest messages; 0 before the start.
    pub fn rate(&self, started: bool, tau_s: f64, live: &[Delivered]) -> f64 {
        if !started {
            return 0.0;
        }
        let s = 1.0 / (1.0 + self.kappa * self.largest_error(tau_s));
        let mut pull = 0.0;
        let mut n = 0.0;
        for d in live.iter().filter(|d| d.msg.flags & STARTED != 0) {
            let age = (tau_s - d.msg.tau_s).clamp(0.0, self.timeout_s);
            pull += d.msg.lambda_s + age * d.msg.lambda_dot - self.lambda;
            n += 1.0;
        }
        s + self.gamma * pull / (1.0 + n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn virtual_time_slows_with_the_largest_known_error() {
        let mut f = FormationFeedback::new(20.0, 2.0, 0.5, 3);
        f.refresh_own(1, 10.0, 0.0);
        assert_relative_eq!(f.rate(true, 10.0, &[]), 1.0);
        // a robot two hops away reports 5 cm: the structure runs at half speed
        f.merge(&[PeerEntry::error(
            3,
            ErrorEntry {
                stamp_s: 9.9,
                error_m: 0.05,
            },
        )]);
        assert_relative_eq!(f.rate(true, 10.0, &[]), 0.5);
        // and forgets it once the entry is older than the timeout
        assert_relative_eq!(f.rate(true, 10.5, &[]), 1.0);
        assert_eq!(
            f.rate(false, 10.0, &[]),
            0.0,
            "nothing moves before the start"
        );
    }

    #[test]
    fn older_entries_do_not_overwrite_newer_ones() {
        let mut f = FormationFeedback::new(20.0, 2.0, 0.5, 3);
        f.refresh_own(3, 5.0, 0.01);
        let older = ErrorEntry {
            stamp_s: 4.0,
            error_m: 1.0,
        };
        // and an entry about a robot the group does not have changes nothing
        f.merge(&[PeerEntry::error(3, older), PeerEntry::error(9, older)]);
        assert_relative_eq!(f.largest_error(5.0), 0.01);
    }

    #[test]
    fn virtual_times_agree_by_consensus() {
        let mut f = FormationFeedback::new(20.0, 2.0, 0.5, 3);
        f.lambda = 1.0;
        let mut msg = shared_types::messages::PeerMessage::empty(2).header;
        msg.flags = STARTED;
        msg.tau_s = 10.0;
        msg.lambda_s = 2.0;
        msg.lambda_dot = 1.0;
        let d = Delivered {
            msg,
            echo: None,
            arrival_clock_s: 10.0,
        };
        // s = 1 plus γ (2 − 1) / 2 = 1
        assert_relative_eq!(f.rate(true, 10.0, &[d]), 2.0);
    }
}
