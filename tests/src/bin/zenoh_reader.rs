//! A reader outside a run, for the tests: a Zenoh peer with certificate NAME of the run
//! CA in CERTS that connects to ENDPOINTs, subscribes to every key expression of KEYS
//! (comma-separated), says `read <key>` on stdout when its first sample arrives and
//! `subscribed` once its subscribers are declared, and then serves on until killed.
//! Its lease is Zenoh's default (10 s), as a viewer that configures nothing has.
//!
//! `zenoh_reader CERTS NAME KEYS ENDPOINT...`

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use zenoh::Wait;

/// Zenoh's default lease, ms.
const DEFAULT_LEASE_MS: u64 = 10_000;

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [certs, name, keys, endpoints @ ..] = &args[..] else {
        eprintln!("usage: zenoh_reader CERTS NAME KEYS ENDPOINT...");
        return std::process::ExitCode::from(2);
    };
    let identity = match group_proc::hosts::certs::Identity::load(std::path::Path::new(certs), name)
    {
        Ok(id) => id,
        Err(e) => {
            eprintln!("zenoh_reader: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let links = group_proc::hosts::net::Links::Tls(Box::new(identity));
    let session = match group_proc::hosts::net::open(&[], endpoints, DEFAULT_LEASE_MS, &links, None)
    {
        Ok(s) => s,
        Err(e) => {
            eprintln!("zenoh_reader: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let first = Arc::new(AtomicBool::new(false));
    let mut subscribers = Vec::new();
    for key in keys.split(',') {
        let first = Arc::clone(&first);
        let declared = session
            .declare_subscriber(key.to_owned())
            .callback(move |sample| {
                if !first.swap(true, Ordering::SeqCst) {
                    println!("read {}", sample.key_expr());
                    let _ = std::io::stdout().flush();
                }
            })
            .wait();
        match declared {
            Ok(s) => subscribers.push(s),
            Err(e) => {
                eprintln!("zenoh_reader: subscribe {key}: {e}");
                return std::process::ExitCode::FAILURE;
            }
        }
    }
    println!("subscribed");
    let _ = std::io::stdout().flush();
    loop {
        std::thread::park();
    }
}
