//! The supervisor's own liveness. Its loop beats once a round, naming what it does
//! next; a thread of its own says so on stderr when one step has taken longer than
//! [`STUCK_AFTER`], and again every [`STUCK_AFTER`] while it stays stuck. Every wait in
//! the loop is bounded, so this should never speak — it is there because a supervisor
//! stuck in a call (iceoryx2's, say) was once silent for the whole of a run's deadline:
//! a stall is reported, never silent, the supervisor's own included.

use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// A step that takes this long is reported.
pub const STUCK_AFTER: Duration = Duration::from_secs(5);

struct Shared {
    /// When the current step began, what it is, and whether to stop.
    state: Mutex<(Instant, &'static str, bool)>,
    stop: Condvar,
}

/// Dropped, its thread ends.
pub struct Heartbeat {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Heartbeat {
    /// Starts the watching thread (a heartbeat that cannot start one watches nothing,
    /// and says so).
    pub fn start() -> Self {
        let shared = Arc::new(Shared {
            state: Mutex::new((Instant::now(), "starting", false)),
            stop: Condvar::new(),
        });
        let watched = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("heartbeat".into())
            .spawn(move || watch(&watched))
            .map_err(|e| tracing::warn!("the supervisor's heartbeat thread did not start: {e}"))
            .ok();
        Self { shared, thread }
    }

    /// The loop is about to do `what`.
    pub fn beat(&self, what: &'static str) {
        if let Ok(mut s) = self.shared.state.lock() {
            (s.0, s.1) = (Instant::now(), what);
        }
    }
}

fn watch(shared: &Shared) {
    let Ok(mut s) = shared.state.lock() else {
        return;
    };
    let mut said: Option<(Instant, Instant)> = None;
    loop {
        let (guard, _) = match shared.stop.wait_timeout(s, Duration::from_millis(500)) {
            Ok(r) => r,
            Err(_) => return,
        };
        s = guard;
        let (since, what, stop) = *s;
        if stop {
            return;
        }
        let stuck = since.elapsed();
        let due = match said {
            Some((step, at)) => step != since || at.elapsed() >= STUCK_AFTER,
            None => true,
        };
        if stuck >= STUCK_AFTER && due {
            tracing::error!(
                "the supervisor has been stuck for {:.0} s in one step: {what}",
                stuck.as_secs_f64()
            );
            said = Some((since, Instant::now()));
        }
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        if let Ok(mut s) = self.shared.state.lock() {
            s.2 = true;
        }
        self.shared.stop.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_beat_names_the_step_and_a_drop_ends_the_thread() {
        let h = Heartbeat::start();
        h.beat("take telemetry");
        let (since, what, stop) = *h.shared.state.lock().expect("state");
        assert_eq!(what, "take telemetry");
        assert!(since.elapsed() < STUCK_AFTER && !stop);
        let shared = Arc::clone(&h.shared);
        // (the drop joins the thread: this test would not end if it did not stop)
        drop(h);
        assert!(shared.state.lock().expect("state").2);
        assert_eq!(Arc::strong_count(&shared), 1, "the thread let go of it");
    }
}
