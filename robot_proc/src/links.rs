//! The communication model, applied on the receiving side (model.md §6, §13, §16).
//!
//! Every directed link j → i has a hold queue: a message j sent at tick k is released to
//! robot i at tick k + d + J, J uniform in −jitter..=jitter (d − jitter ≥ 1), or dropped. The draws come from one seeded stream
//! per link, drawn once per message in send order (loss first, then jitter), so they do
//! not depend on process scheduling: lockstep multi-process and in-process runs agree bit
//! for bit. Counters are taken when a message is *released*, which is also independent of
//! when the transport handed it over.
//!
//! A message is checked before it enters a queue; one with non-finite numbers, entries
//! its header does not count, from a robot that is not a neighbour, or stamped with a
//! tick still to come is rejected and counted, and never reaches the controller.
//!
//! A message is read where the transport holds it and only what robot i uses is kept:
//! the header, the echo of i's own message and, with formation feedback, the error
//! entries. So a held message is small whatever the sender's neighbourhood.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared_types::messages::{Echo, LinkStats, PeerEntry, PeerHeader, PeerView};
use shared_types::MAX_ROBOTS;
use std::collections::VecDeque;

/// The model of one link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkModel {
    /// Mean delay d, ticks.
    pub delay_ticks: u32,
    /// The delay varies uniformly within d ± jitter, ticks (d − jitter ≥ 1).
    pub jitter_ticks: u32,
    /// Probability of losing a message.
    pub loss: f64,
    /// A link is alive while its newest message arrived less than this long ago, s.
    pub timeout_s: f64,
}

/// A released message, as far as the receiver keeps it, and when it arrived (in the
/// receiver's hardware clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Delivered {
    /// The message's header as sent.
    pub msg: PeerHeader,
    /// The sender's echo of the receiver's own newest message, if it had one.
    pub echo: Option<Echo>,
    /// c_i at delivery, s (t2/t4 of model.md §8).
    pub arrival_clock_s: f64,
}

/// A message in a hold queue: what the receiver keeps of it until it is due.
#[derive(Debug, Clone)]
struct Held {
    release_tick: u64,
    lost: bool,
    msg: PeerHeader,
    echo: Option<Echo>,
    /// The sender's error table (formation feedback only; else empty).
    errors: Vec<PeerEntry>,
}

#[derive(Debug, Clone)]
struct Link {
    from: u32,
    model: LinkModel,
    rng: ChaCha8Rng,
    queue: VecDeque<Held>,
    newest: Option<Delivered>,
    stats: LinkStats,
}

/// Why a message was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// The sender is not a neighbour of this robot (or not a robot of the run).
    #[error("message from robot {0}, which is not a neighbour")]
    UnknownSender(u32),
    /// A number in the message is NaN or infinite.
    #[error("message from robot {0} has a non-finite field")]
    NotFinite(u32),
    /// The message's entries are not what its header counts, or name no robot.
    #[error("message from robot {0}: {1}")]
    Malformed(u32, shared_types::messages::PeerShapeError),
    /// The message claims a tick that has not happened yet.
    #[error("message from robot {from} stamped tick {tick}, now is {now}")]
    FromTheFuture {
        /// Sender.
        from: u32,
        /// Its tick.
        tick: u64,
        /// The receiver's tick.
        now: u64,
    },
}

/// The seed of link j → i's random stream: splitmix64 of (scenario seed, j, i).
pub fn link_seed(seed: u64, from: u32, to: u32) -> u64 {
    let mut z = seed ^ ((from as u64) << 32 | to as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Robot i's incoming links.
#[derive(Debug, Clone)]
pub struct Inbox {
    me: u32,
    timeout_s: f64,
    /// Whether the error tables are kept for delivery (formation feedback).
    keep_errors: bool,
    links: Vec<Link>,
    /// The index in `links` of the link from robot j at j − 1 ([`NO_LINK`]: j is not a
    /// neighbour), so that a message finds its link in one look however many there are.
    index: [u8; MAX_ROBOTS],
    rejected: u64,
}

/// [`Inbox::index`] of a robot that is not a neighbour.
const NO_LINK: u8 = u8::MAX;

impl Inbox {
    /// Links from each neighbour (id and link model) to robot `me`, seeded from the
    /// scenario `seed`; `timeout_s` is every link's liveness timeout. The senders' error
    /// tables are kept only with `keep_errors` (formation feedback).
    pub fn new(
        me: u32,
        neighbours: &[(u32, LinkModel)],
        timeout_s: f64,
        seed: u64,
        keep_errors: bool,
    ) -> Self {
        let links = neighbours
            .iter()
            .map(|&(from, model)| Link {
                from,
                model,
                rng: ChaCha8Rng::seed_from_u64(link_seed(seed, from, me)),
                queue: VecDeque::new(),
                newest: None,
                stats: LinkStats {
                    from,
                    ..LinkStats::default()
                },
            })
            .collect::<Vec<_>>();
        let mut index = [NO_LINK; MAX_ROBOTS];
        for (n, link) in links.iter().enumerate() {
            // (a scenario's ids are 1..=MAX_ROBOTS, each once; MAX_ROBOTS links fit
            // under NO_LINK)
            let slot = (link.from as usize)
                .checked_sub(1)
                .and_then(|j| index.get_mut(j));
            if let Some(slot) = slot.filter(|s| **s == NO_LINK) {
                *slot = n as u8;
            }
        }
        Self {
            me,
            timeout_s,
            keep_errors,
            links,
            index,
            rejected: 0,
        }
    }

    /// The index of the link from robot `from`, if it is a neighbour.
    fn link_of(&self, from: u32) -> Option<usize> {
        let at = *self.index.get((from as usize).checked_sub(1)?)?;
        (at != NO_LINK).then_some(at as usize)
    }

    /// Whether the robot has any incoming link at all.
    pub fn has_links(&self) -> bool {
        !self.links.is_empty()
    }

    /// The links' liveness timeout, s.
    pub fn timeout_s(&self) -> f64 {
        self.timeout_s
    }

    /// Takes a message from the transport (any time up to the tick it is due), read
    /// where it lies: what the robot uses of it is copied into the link's hold queue.
    pub fn accept(&mut self, msg: PeerView<'_>, now_tick: u64) -> Result<(), Rejection> {
        let at = match self.check(&msg, now_tick) {
            Ok(at) => at,
            Err(e) => {
                self.rejected += 1;
                return Err(e);
            }
        };
        let link = &mut self.links[at];
        let m = link.model;
        let lost = link.rng.gen::<f64>() < m.loss;
        let j = m.jitter_ticks as i64;
        let jitter = if j > 0 { link.rng.gen_range(-j..=j) } else { 0 };
        let delay = (m.delay_ticks as i64 + jitter).max(1) as u64;
        link.queue.push_back(Held {
            release_tick: msg.header.tick + delay,
            lost,
            msg: *msg.header,
            echo: msg.echo_of(self.me),
            errors: if self.keep_errors {
                msg.errors().to_vec()
            } else {
                Vec::new()
            },
        });
        Ok(())
    }

    /// Whether `msg` may enter a queue; if so, the index of its link.
    fn check(&self, msg: &PeerView<'_>, now_tick: u64) -> Result<usize, Rejection> {
        let from = msg.header.from;
        let at = self.link_of(from).ok_or(Rejection::UnknownSender(from))?;
        msg.check_shape()
            .map_err(|e| Rejection::Malformed(from, e))?;
        // every float of the message: the wire's own description of it
        let finite = shared_types::wire::all_finite(msg.header)
            && msg.entries.iter().all(shared_types::wire::all_finite);
        if !finite {
            return Err(Rejection::NotFinite(from));
        }
        if msg.header.tick > now_tick {
            return Err(Rejection::FromTheFuture {
                from,
                tick: msg.header.tick,
                now: now_tick,
            });
        }
        Ok(at)
    }

    /// Releases everything due at `tick`, stamped with the receiver's clocks; calls
    /// `on_delivery` for each released message in queue order, with the sender's error
    /// table (empty unless the inbox keeps them). Returns nothing: the newest message
    /// per link is kept ([`Inbox::newest`]).
    pub fn deliver(
        &mut self,
        tick: u64,
        clock_s: f64,
        tau_s: f64,
        mut on_delivery: impl FnMut(&Delivered, &[PeerEntry]),
    ) {
        let timeout = self.timeout_s;
        for link in &mut self.links {
            // one turn of the queue: what is due goes, the rest keeps its order
            for _ in 0..link.queue.len() {
                let Some(held) = link.queue.pop_front() else {
                    break;
                };
                if held.release_tick > tick {
                    link.queue.push_back(held);
                    continue;
                }
                link.stats.sent += 1;
                if held.lost {
                    link.stats.dropped += 1;
                    continue;
                }
                let d = Delivered {
                    msg: held.msg,
                    echo: held.echo,
                    arrival_clock_s: clock_s,
                };
                let age = (tau_s - held.msg.tau_s).clamp(0.0, timeout);
                link.stats.age_max_s = link.stats.age_max_s.max(age);
                on_delivery(&d, &held.errors);
                if link.newest.is_none_or(|n| held.msg.clock_s > n.msg.clock_s) {
                    link.newest = Some(d);
                }
            }
        }
    }

    /// Every link's newest message, in the order of the neighbours given to
    /// [`Inbox::new`], with its sender.
    pub fn newest_all(&self) -> impl Iterator<Item = (u32, &Delivered)> + '_ {
        self.links
            .iter()
            .filter_map(|l| l.newest.as_ref().map(|d| (l.from, d)))
    }

    /// The newest message from `from` (highest send stamp), if any arrived.
    pub fn newest(&self, from: u32) -> Option<&Delivered> {
        self.link_of(from)
            .and_then(|at| self.links[at].newest.as_ref())
    }

    /// g_ij: the newest message from `from` arrived less than `timeout_s` ago (c_i).
    pub fn alive(&self, from: u32, clock_s: f64) -> bool {
        self.newest(from)
            .is_some_and(|d| clock_s - d.arrival_clock_s < self.timeout_s)
    }

    /// The neighbours whose link is alive, with their newest message, in id order.
    pub fn live(&self, clock_s: f64) -> impl Iterator<Item = &Delivered> + '_ {
        let timeout = self.timeout_s;
        self.links.iter().filter_map(move |l| {
            l.newest
                .as_ref()
                .filter(|d| clock_s - d.arrival_clock_s < timeout)
        })
    }

    /// Drops everything known about `from` (it restarted as a fresh process).
    pub fn forget(&mut self, from: u32) {
        if let Some(at) = self.link_of(from) {
            self.links[at].newest = None;
        }
    }

    /// Counters per link, in the order of the links.
    pub fn stats(&self) -> Vec<LinkStats> {
        let mut all = Vec::with_capacity(self.links.len());
        self.stats_into(&mut all);
        all
    }

    /// [`Inbox::stats`] into `all` (emptied first), in the room it has.
    pub fn stats_into(&self, all: &mut Vec<LinkStats>) {
        all.clear();
        all.extend(self.links.iter().map(|l| l.stats));
    }

    /// Messages refused so far.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::messages::PeerMessage;

    fn model(delay: u32, jitter: u32, loss: f64) -> LinkModel {
        LinkModel {
            delay_ticks: delay,
            jitter_ticks: jitter,
            loss,
            timeout_s: 0.5,
        }
    }

    fn msg(from: u32, tick: u64) -> PeerMessage {
        let mut m = PeerMessage::empty(from);
        m.header.tick = tick;
        m.header.clock_s = tick as f64 * 0.01;
        m.header.tau_s = m.header.clock_s;
        m
    }

    /// Sends one message a tick from robot 2 and returns the ticks at which robot 1
    /// received each (by send tick).
    fn run(model: LinkModel, seed: u64, ticks: u64) -> (Vec<(u64, u64)>, LinkStats) {
        let mut inbox = Inbox::new(1, &[(2, model)], model.timeout_s, seed, false);
        let mut got = Vec::new();
        for k in 0..ticks {
            inbox.deliver(k, k as f64 * 0.01, k as f64 * 0.01, |d, _| {
                got.push((d.msg.tick, k))
            });
            inbox.accept(msg(2, k).view(), k).unwrap();
        }
        (got, inbox.stats()[0])
    }

    #[test]
    fn a_message_arrives_after_the_link_delay() {
        let (got, stats) = run(model(10, 0, 0.0), 1, 100);
        assert!(got.iter().all(|&(sent, at)| at == sent + 10));
        assert_eq!(got.len(), 90);
        assert_eq!(stats.dropped, 0);
        assert!((stats.age_max_s - 0.1).abs() < 1e-9);
    }

    #[test]
    fn jitter_stays_within_its_bounds_and_reorders() {
        let (got, _) = run(model(10, 2, 0.0), 7, 2000);
        assert!(got.iter().all(|&(s, a)| (s + 8..=s + 12).contains(&a)));
        for d in 8..=12 {
            assert!(
                got.iter().any(|&(s, a)| a == s + d),
                "delay {d} never drawn"
            );
        }
        assert!(got.windows(2).any(|w| w[1].0 < w[0].0), "jitter reorders");
    }

    #[test]
    fn loss_fraction_matches_its_probability_for_a_seed() {
        let (_, stats) = run(model(1, 0, 0.02), 42, 50_001);
        let fraction = stats.dropped as f64 / stats.sent as f64;
        assert!((fraction - 0.02).abs() < 0.003, "{fraction}");
        let (_, again) = run(model(1, 0, 0.02), 42, 50_001);
        assert_eq!(stats, again, "same seed, same drops");
        let (_, other) = run(model(1, 0, 0.02), 43, 50_001);
        assert_ne!(stats.dropped, other.dropped, "another seed, other drops");
    }

    #[test]
    fn link_dies_after_its_timeout() {
        let mut inbox = Inbox::new(1, &[(2, model(1, 0, 0.0))], 0.5, 1, false);
        inbox.accept(msg(2, 0).view(), 0).unwrap();
        inbox.deliver(1, 0.01, 0.01, |_, _| {});
        assert!(inbox.alive(2, 0.01));
        assert!(inbox.alive(2, 0.50));
        assert!(!inbox.alive(2, 0.52));
        assert_eq!(inbox.live(0.52).count(), 0);
    }

    #[test]
    fn newest_is_the_highest_send_stamp() {
        let mut inbox = Inbox::new(1, &[(2, model(1, 0, 0.0))], 0.5, 1, false);
        inbox.accept(msg(2, 5).view(), 5).unwrap();
        inbox.accept(msg(2, 3).view(), 5).unwrap();
        inbox.deliver(10, 0.1, 0.1, |_, _| {});
        assert_eq!(inbox.newest(2).unwrap().msg.tick, 5);
    }

    #[test]
    fn malformed_messages_are_rejected_and_counted() {
        let mut inbox = Inbox::new(1, &[(2, model(1, 0, 0.0))], 0.5, 1, false);
        let mut nan = msg(2, 1);
        nan.header.xi[1] = f64::NAN;
        assert_eq!(inbox.accept(nan.view(), 3), Err(Rejection::NotFinite(2)));
        assert_eq!(
            inbox.accept(msg(9, 1).view(), 3),
            Err(Rejection::UnknownSender(9))
        );
        assert!(matches!(
            inbox.accept(msg(2, 4).view(), 3),
            Err(Rejection::FromTheFuture { .. })
        ));
        // a slice longer than its header counts, an entry about no robot
        let mut long = msg(2, 1);
        long.entries.push(PeerEntry::default());
        assert!(matches!(
            inbox.accept(long.view(), 3),
            Err(Rejection::Malformed(2, _))
        ));
        long.header.echoes = 1;
        assert!(matches!(
            inbox.accept(long.view(), 3),
            Err(Rejection::Malformed(2, _))
        ));
        assert_eq!(inbox.rejected(), 5);
        inbox.deliver(10, 0.1, 0.1, |_, _| {
            panic!("nothing malformed is delivered")
        });
    }

    #[test]
    fn a_held_message_keeps_the_echo_addressed_to_the_receiver_and_no_other() {
        let echo = |t: f64| Echo {
            sent_clock_s: t,
            received_clock_s: t + 0.1,
        };
        let sent = PeerMessage::new(
            msg(2, 1).header,
            [PeerEntry::echo(3, echo(5.0)), PeerEntry::echo(1, echo(7.0))],
            [],
        );
        let mut inbox = Inbox::new(1, &[(2, model(1, 0, 0.0))], 0.5, 1, false);
        inbox.accept(sent.view(), 1).unwrap();
        let mut got = Vec::new();
        inbox.deliver(2, 0.02, 0.02, |d, errors| {
            got.push(d.echo);
            assert!(
                errors.is_empty(),
                "no error table without formation feedback"
            );
        });
        assert_eq!(got, vec![Some(echo(7.0))]);
    }
}
