//! A SIGTERM is reported to the process however many iceoryx2 calls looked at it first.
//!
//! iceoryx2's own signal record is taken by whoever reads it: a WaitSet's wait reads it
//! (and returns "termination requested", which a caller looping on its own flag
//! ignores), so a process that checked iceoryx2's record after such a wait never saw
//! the SIGTERM. This test is a process of its own, since it sends itself SIGTERM.

use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use shared_types::services::{self, RunPrefix};
use shared_types::transport::{self, Ipc, Transport};

#[test]
fn a_sigterm_is_still_reported_after_a_waitset_saw_it() {
    let prefix = RunPrefix::unique();
    let t = Transport::join(&prefix, "signalled", true).expect("join");
    let reported = {
        let listener = t.listener(&services::cmd_event(&prefix)).expect("listener");
        assert!(!t.termination_requested());
        nix::sys::signal::raise(nix::sys::signal::Signal::SIGTERM).expect("raise");
        // iceoryx2's default: the WaitSet itself handles termination requests
        let waitset = WaitSetBuilder::new().create::<Ipc>().expect("waitset");
        let _guard = waitset
            .attach_notification(listener.inner())
            .expect("attach");
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            std::time::Duration::from_millis(1),
        );
        t.termination_requested()
    };
    transport::leave(t, &prefix, None);
    assert!(reported, "SIGTERM came, and is not reported");
    assert!(transport::run_files(prefix.as_str()).is_empty());
}
