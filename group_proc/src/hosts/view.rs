//! The frames of a run for readers outside it (viewers): a copy of every frame a
//! bridge sends, on the run's viewer keys, published so that a reader that stops
//! reading slows nothing of the run.
//!
//! Zenoh's congestion control belongs to a publisher, not to a subscriber: a put with
//! `Block` — every frame of a lockstep run, which must not be lost — waits for the
//! transmission queue of every session subscribed to its key, a stopped reader's too,
//! up to Zenoh's `wait_before_close` (5 s), after which that reader's link is closed.
//! So a run's own keys are its members' alone (the access control of [`super::acl`]
//! refuses a viewer's subscription to them and drops whatever of them would still go to
//! a viewer), and viewers read a copy:
//!
//! * on [`key`]: the frame of `formation/<run>/<route>` on `formation/<run>/view/<route>`,
//!   unchanged (still sealed for the route's own key, [`super::seal`]),
//! * with `CongestionControl::Drop`, priority `DataLow`, batched (not express): a
//!   viewer whose queue is full loses copies, and Zenoh drops at once, without waiting,
//!   while that queue stays full,
//! * put by a thread of its own, fed through a bounded queue that the bridge's sender
//!   never waits on (a copy that finds it full is dropped and counted): not even
//!   Zenoh's wait before a drop (`wait_before_drop`) is spent by the run,
//! * in batches: the sender wakes the thread only for the first copy of a batch, and
//!   the thread takes what came over [`BATCH`] before it puts them. A wake-up of a
//!   sleeping thread per frame cost the run about a fifth of its speed on a 2-core VM
//!   (a futex wake there is ~35 µs, and lockstep sends thousands of frames a second);
//!   a viewer sees frames up to [`BATCH`] late instead,
//! * only while a viewer subscribes to the route's copy (Zenoh's matching status): a run
//!   that nobody views pays one atomic load per frame.

use shared_types::services::{keys, RunPrefix};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;
use zenoh::Wait;

/// Copies waiting for the viewers' thread at most; beyond, they are dropped.
const QUEUE: usize = 1024;

/// How long the viewers' thread gathers copies after the first of a batch.
pub const BATCH: Duration = Duration::from_millis(10);

/// The viewers' copy of member key `key` of run `run`: `formation/<run>/view/<route>`
/// for `formation/<run>/<route>` (None for a key outside the run's).
pub fn key(run: &RunPrefix, key: &str) -> Option<String> {
    let route = key.strip_prefix(&keys::run(run))?.strip_prefix('/')?;
    Some(format!("{}/{route}", keys::view(run)))
}

/// Copies handed over and not yet put, by route index.
#[derive(Default)]
struct Pending {
    copies: Vec<(usize, Vec<u8>)>,
    /// No more copies come: the thread puts what is here and ends.
    closed: bool,
}

/// The queue between the bridge's sender and the viewers' thread.
#[derive(Default)]
struct Queue {
    pending: Mutex<Pending>,
    /// Notified for the first copy of a batch, and at close.
    woken: Condvar,
}

impl Queue {
    fn pending(&self) -> std::sync::MutexGuard<'_, Pending> {
        // a panic while holding the lock leaves nothing half done: a Vec and a flag
        self.pending.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The next batch: waits for a first copy, then gathers for [`BATCH`] (or to the
    /// close). None once closed and empty.
    fn next_batch(&self) -> Option<Vec<(usize, Vec<u8>)>> {
        let mut p = self.pending();
        while p.copies.is_empty() && !p.closed {
            p = self.woken.wait(p).unwrap_or_else(|e| e.into_inner());
        }
        if !p.closed {
            p = self
                .woken
                .wait_timeout_while(p, BATCH, |p| !p.closed)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        if p.copies.is_empty() {
            return None;
        }
        Some(std::mem::take(&mut p.copies))
    }
}

/// A bridge's copies of its outbound routes' frames for the viewers, by route index.
pub struct ViewCopy {
    /// Per route: whether a viewer subscribes to its copy now.
    watched: Vec<Arc<AtomicBool>>,
    queue: Arc<Queue>,
    /// Copies dropped because the viewers' thread was behind.
    dropped: AtomicU64,
    thread: Option<std::thread::JoinHandle<()>>,
    /// Held while the copies go out.
    _listeners: Vec<zenoh::matching::MatchingListener<()>>,
}

impl ViewCopy {
    /// Declares a viewers' publisher for each of `member_keys` (run `run`'s keys of the
    /// bridge's outbound routes, in route order) and starts the thread that puts the
    /// copies.
    pub fn open(
        session: &zenoh::Session,
        run: &RunPrefix,
        member_keys: &[String],
    ) -> Result<Self, crate::hosts::net::NetError> {
        use zenoh::qos::{CongestionControl, Priority};
        let declare_error =
            |what: &'static str, key: &str, e: zenoh::Error| crate::hosts::net::NetError::Key {
                what,
                key: key.to_owned(),
                detail: e.to_string(),
            };
        let mut publishers = Vec::new();
        let mut watched = Vec::new();
        let mut listeners = Vec::new();
        for member in member_keys {
            let view = key(run, member).ok_or_else(|| crate::hosts::net::NetError::Key {
                what: "copy for the viewers",
                key: member.clone(),
                detail: "not a key of this run".into(),
            })?;
            let publisher = session
                .declare_publisher(view.clone())
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::DataLow)
                .express(false)
                .wait()
                .map_err(|e| declare_error("declare publisher", &view, e))?;
            let flag = Arc::new(AtomicBool::new(false));
            let set = Arc::clone(&flag);
            listeners.push(
                publisher
                    .matching_listener()
                    .callback(move |status| set.store(status.matching(), Ordering::Relaxed))
                    .wait()
                    .map_err(|e| declare_error("declare matching listener", &view, e))?,
            );
            publishers.push(publisher);
            watched.push(flag);
        }
        let queue = Arc::new(Queue::default());
        let from = Arc::clone(&queue);
        let thread = std::thread::Builder::new()
            .name("view".into())
            .spawn(move || {
                while let Some(batch) = from.next_batch() {
                    for (k, frame) in batch {
                        if let Some(p) = publishers.get(k) {
                            // a put fails only when the session is closing
                            let _ = p.put(frame).wait();
                        }
                    }
                }
            })
            .map_err(|e| crate::hosts::net::NetError::Key {
                what: "start the thread of",
                key: keys::view(run),
                detail: e.to_string(),
            })?;
        Ok(Self {
            watched,
            queue,
            dropped: AtomicU64::new(0),
            thread: Some(thread),
            _listeners: listeners,
        })
    }

    /// Hands a copy of route `k`'s `frame` to the viewers, if one reads that route's
    /// copy; never waits (but for the queue's lock, which the thread holds only to swap
    /// the batch out).
    pub fn offer(&self, k: usize, frame: &[u8]) {
        if !self
            .watched
            .get(k)
            .is_some_and(|w| w.load(Ordering::Relaxed))
        {
            return;
        }
        let mut p = self.queue.pending();
        if p.closed {
            return;
        }
        if p.copies.len() >= QUEUE {
            drop(p);
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        p.copies.push((k, frame.to_vec()));
        if p.copies.len() == 1 {
            self.queue.woken.notify_one();
        }
    }

    /// Copies dropped so far because the viewers' thread was behind (copies Zenoh
    /// drops for a viewer's full queue are not counted here).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl Drop for ViewCopy {
    fn drop(&mut self) {
        // the thread puts what is queued, then ends
        self.queue.pending().closed = true;
        self.queue.woken.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_go_in_batches_and_what_is_queued_at_the_close_still_goes() {
        let q = Queue::default();
        let push = |k: usize| {
            q.pending().copies.push((k, vec![k as u8]));
            q.woken.notify_one();
        };
        push(0);
        push(1);
        let started = std::time::Instant::now();
        let batch = q.next_batch().expect("a batch");
        assert_eq!(batch.iter().map(|c| c.0).collect::<Vec<_>>(), [0, 1]);
        // gathered for a while after the first copy, not woken per copy
        assert!(started.elapsed() >= BATCH);
        push(2);
        q.pending().closed = true;
        // closed: what is queued comes at once, then nothing
        assert_eq!(q.next_batch().map(|b| b.len()), Some(1));
        assert!(q.next_batch().is_none());
    }

    #[test]
    fn a_routes_copy_is_under_the_runs_viewer_keys() {
        let run = RunPrefix::new("fm_1_").expect("run");
        assert_eq!(
            key(&run, &keys::state(&run, 3)).as_deref(),
            Some("formation/fm_1/view/state/3")
        );
        assert_eq!(
            key(&run, &keys::control(&run)).as_deref(),
            Some("formation/fm_1/view/control")
        );
        assert_eq!(key(&run, "formation/fm_10/state/3"), None);
        assert_eq!(key(&run, "formation/other/state/3"), None);
    }
}
