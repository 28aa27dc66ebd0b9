//! The wake-up path of a run on one host: a tick word and a doorbell in shared memory
//! (docs/model.md §13, "Wake-ups").
//!
//! The data stays on iceoryx2 publish/subscribe; these words only say "look now". One
//! file per run, `/dev/shm/<prefix>lockstep` (named with the run's prefix, so
//! [`crate::transport::run_files`] finds it and the run's clean-up removes it), made by
//! the supervisor before any child starts and mapped by the plant and every robot:
//!
//! * **tick** — the plant adds one after publishing a tick's states and wakes every
//!   robot with one broadcast futex wake (an iceoryx2 event would be one socket send
//!   per robot);
//! * **done / want** — each robot adds one to `done` after publishing its command; the
//!   plant sets `want` to the count at which the tick is complete, and only the robot
//!   that reaches it rings the plant's doorbell: one wake-up of the plant per tick;
//! * **bell** — the plant's doorbell, rung by that robot and by everyone who has news
//!   for the plant on its iceoryx2 event (a robot's ready call, the supervisor's control
//!   messages and acknowledgements), who also adds one to **news**: the plant looks at
//!   its event's notifications only when `news` moved, so its waits read shared memory
//!   and make one futex call at most.
//!
//! Wake-ups are hints: every waiter re-reads the data, and every wait has a timeout after
//! which the liveness checks run, as before. A lost or early wake costs a wait slice or
//! a look, never a result. Across hosts there is no such file: every process keeps the
//! iceoryx2 events (a bridge blocks on them in a WaitSet, which needs descriptors).

use crate::services::RunPrefix;
use crate::shm_words::{self, Mapping};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// Each word on its own cache line (16 words apart), so that the robots' completions
/// do not bounce the line the robots wait on.
const STRIDE: usize = 16;
const TICK: usize = 0;
const DONE: usize = STRIDE;
const WANT: usize = 2 * STRIDE;
const BELL: usize = 3 * STRIDE;
const NEWS: usize = 4 * STRIDE;

/// The run's wake-up words, mapped.
#[derive(Debug)]
pub struct Words {
    map: Mapping,
    /// The file, removed when the creator's handle is dropped.
    owned: Option<PathBuf>,
}

/// Where run `prefix` keeps its words.
pub fn path(prefix: &RunPrefix) -> PathBuf {
    PathBuf::from("/dev/shm").join(format!("{prefix}lockstep"))
}

impl Words {
    /// Creates the run's file (it must not exist yet) and maps it; the file is removed
    /// when the returned handle is dropped.
    pub fn create(prefix: &RunPrefix) -> std::io::Result<Self> {
        let p = path(prefix);
        Ok(Self {
            map: Mapping::create(&p)?,
            owned: Some(p),
        })
    }

    /// Maps the run's file, if the run has one (`None`: the run uses iceoryx2 events
    /// only, as across hosts).
    pub fn open(prefix: &RunPrefix) -> std::io::Result<Option<Self>> {
        match Mapping::open(&path(prefix)) {
            Ok(map) => Ok(Some(Self { map, owned: None })),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// The tick word (robots wait on it).
    pub fn tick(&self) -> &AtomicU32 {
        self.map.word(TICK)
    }

    /// The plant's doorbell (the plant waits on it).
    pub fn bell(&self) -> &AtomicU32 {
        self.map.word(BELL)
    }

    /// How many times someone announced news on the plant's iceoryx2 event.
    pub fn news(&self) -> u32 {
        self.map.word(NEWS).load(Ordering::Acquire)
    }

    /// Plant: a tick's states are published; wakes every robot (one system call).
    pub fn publish_tick(&self) {
        self.tick().fetch_add(1, Ordering::Release);
        shm_words::wake(self.tick(), u32::MAX);
    }

    /// Plant, before publishing a tick's states: the tick is complete after `robots`
    /// more completions; the robot whose completion reaches that count rings.
    pub fn expect(&self, robots: u32) {
        let done = self.map.word(DONE).load(Ordering::Acquire);
        self.map
            .word(WANT)
            .store(done.wrapping_add(robots), Ordering::Release);
    }

    /// Robot, after publishing its command: counts it; rings the plant if it completes
    /// the tick (or comes after: a late count rings too, so none is missed).
    pub fn command_done(&self) {
        let done = self
            .map
            .word(DONE)
            .fetch_add(1, Ordering::AcqRel)
            .wrapping_add(1);
        let want = self.map.word(WANT).load(Ordering::Acquire);
        // wrapping comparison: done has reached want (the counts wrap after 2^32)
        if (done.wrapping_sub(want) as i32) >= 0 {
            self.ring();
        }
    }

    /// Wakes the plant (after publishing something it waits for).
    pub fn ring(&self) {
        self.bell().fetch_add(1, Ordering::Release);
        shm_words::wake(self.bell(), 1);
    }

    /// Wakes the plant to look at its iceoryx2 event (after notifying it).
    pub fn ring_news(&self) {
        self.map.word(NEWS).fetch_add(1, Ordering::Release);
        self.ring();
    }
}

impl Drop for Words {
    fn drop(&mut self) {
        if let Some(p) = &self.owned {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Waits at most `timeout` until `word` is no longer `seen` or `ready()` (the data is
/// there), as `strategy` says: `block` sleeps in one futex wait (no spinning), `spin`
/// first polls for `spin`, `poll` reads shared memory until the timeout (no system
/// call). Returns whether the word moved or the data came; a signal or a spurious wake
/// may end the wait early (the caller re-checks, as after a timeout).
pub fn wait_word(
    word: &AtomicU32,
    seen: u32,
    timeout: Duration,
    spin: Option<Duration>,
    mut ready: impl FnMut() -> bool,
) -> bool {
    let moved = |w: &AtomicU32| w.load(Ordering::Acquire) != seen;
    if moved(word) || ready() {
        return true;
    }
    if timeout.is_zero() {
        return false;
    }
    if let Some(budget) = spin {
        let budget = budget.min(timeout);
        let start = Instant::now();
        while start.elapsed() < budget {
            if moved(word) || ready() {
                return true;
            }
            std::hint::spin_loop();
        }
        if budget == timeout {
            return false;
        }
    }
    shm_words::wait(word, seen, timeout);
    moved(word) || ready()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words() -> (Words, Words) {
        let prefix = RunPrefix::unique();
        let a = Words::create(&prefix).unwrap();
        let b = Words::open(&prefix).unwrap().expect("the file exists");
        (a, b)
    }

    #[test]
    fn a_run_without_the_file_has_no_words_and_the_creator_removes_it() {
        let prefix = RunPrefix::unique();
        assert!(Words::open(&prefix).unwrap().is_none());
        let a = Words::create(&prefix).unwrap();
        assert!(path(&prefix).exists());
        assert!(Words::create(&prefix).is_err(), "made twice");
        assert!(crate::transport::run_files(prefix.as_str()).contains(&path(&prefix)));
        drop(a);
        assert!(!path(&prefix).exists());
    }

    #[test]
    fn only_the_completion_that_completes_the_tick_rings_and_later_ones_too() {
        let (plant, robot) = words();
        plant.expect(3);
        let bell = plant.bell().load(Ordering::Acquire);
        robot.command_done();
        robot.command_done();
        assert_eq!(plant.bell().load(Ordering::Acquire), bell);
        robot.command_done();
        assert_eq!(plant.bell().load(Ordering::Acquire), bell + 1);
        // a completion counted late (after the plant set the next tick's count) rings
        // early rather than never
        plant.expect(2);
        robot.command_done();
        robot.command_done();
        assert_eq!(plant.bell().load(Ordering::Acquire), bell + 2);
        robot.command_done();
        assert_eq!(plant.bell().load(Ordering::Acquire), bell + 3);
    }

    #[test]
    fn the_counts_compare_across_their_wrap() {
        let (plant, robot) = words();
        plant.map.word(DONE).store(u32::MAX - 1, Ordering::Release);
        plant.expect(3);
        let bell = plant.bell().load(Ordering::Acquire);
        robot.command_done();
        robot.command_done();
        assert_eq!(plant.bell().load(Ordering::Acquire), bell);
        robot.command_done();
        assert_eq!(plant.bell().load(Ordering::Acquire), bell + 1);
    }

    #[test]
    fn news_moves_the_bell_and_the_news() {
        let (plant, robot) = words();
        let (bell, news) = (plant.bell().load(Ordering::Acquire), plant.news());
        robot.ring();
        assert_eq!(plant.news(), news);
        robot.ring_news();
        assert_eq!(plant.news(), news + 1);
        assert_eq!(plant.bell().load(Ordering::Acquire), bell + 2);
    }

    #[test]
    fn a_blocked_robot_is_woken_by_the_tick_and_a_plant_by_its_bell() {
        let (plant, robot) = words();
        let robot = std::sync::Arc::new(robot);
        let r = robot.clone();
        let seen = robot.tick().load(Ordering::Acquire);
        let waiter = std::thread::spawn(move || {
            // a wait far longer than any test: only the wake ends it in time
            let start = Instant::now();
            while r.tick().load(Ordering::Acquire) == seen {
                wait_word(r.tick(), seen, Duration::from_secs(60), None, || false);
            }
            r.command_done();
            start.elapsed()
        });
        plant.expect(1);
        let bell = plant.bell().load(Ordering::Acquire);
        plant.publish_tick();
        while plant.bell().load(Ordering::Acquire) == bell {
            wait_word(plant.bell(), bell, Duration::from_secs(60), None, || false);
        }
        assert!(waiter.join().unwrap() < Duration::from_secs(60));
    }

    #[test]
    fn ready_data_ends_every_strategy_at_once_and_poll_keeps_its_timeout() {
        let (plant, _) = words();
        let seen = plant.tick().load(Ordering::Acquire);
        for spin in [None, Some(Duration::from_micros(30)), Some(Duration::MAX)] {
            assert!(wait_word(
                plant.tick(),
                seen,
                Duration::from_secs(60),
                spin,
                || true
            ));
        }
        let start = Instant::now();
        let polled = wait_word(
            plant.tick(),
            seen,
            Duration::from_millis(5),
            Some(Duration::MAX),
            || false,
        );
        assert!(!polled);
        assert!(start.elapsed() >= Duration::from_millis(5));
    }
}
