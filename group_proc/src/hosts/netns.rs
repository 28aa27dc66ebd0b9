//! Two hosts on one machine: a pair of Linux network namespaces joined by a veth pair
//! (root and iproute2's `ip`). The cross-host tests and `bench --cross-host` run a
//! run's hosts in them; the namespaces share the machine's `/dev/shm` and clock, so
//! only per-host prefixes keep the hosts' shared memory apart, and one-way latencies
//! between them can be read from one clock.

use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

/// Two network namespaces `a` (10.213.0.1) and `b` (10.213.0.2) joined by a veth pair;
/// dropped, both are deleted (and the veth with them).
#[derive(Debug)]
pub struct Netns {
    /// The namespaces' names.
    pub names: [String; 2],
    /// Their addresses.
    pub addrs: [&'static str; 2],
    veth: [String; 2],
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run `ip` (iproute2): {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Netns {
    /// Creates the pair; needs root (CAP_NET_ADMIN) and `ip`.
    pub fn create() -> Result<Netns, String> {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let names = [format!("fm{pid}x{n}a"), format!("fm{pid}x{n}b")];
        // interface names have at most 15 characters
        let tag = (pid % 100_000) * 10 + n % 10;
        let veth = [format!("fv{tag}a"), format!("fv{tag}b")];
        let ns = Netns {
            names,
            addrs: ["10.213.0.1", "10.213.0.2"],
            veth,
        };
        ns.setup()?;
        Ok(ns)
    }

    fn setup(&self) -> Result<(), String> {
        let [a, b] = &self.names;
        let [va, vb] = &self.veth;
        ip(&["netns", "add", a])?;
        ip(&["netns", "add", b])?;
        ip(&["link", "add", va, "type", "veth", "peer", "name", vb])?;
        ip(&["link", "set", va, "netns", a])?;
        ip(&["link", "set", vb, "netns", b])?;
        for (ns, dev, addr) in [(a, va, self.addrs[0]), (b, vb, self.addrs[1])] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(())
    }

    /// A command that runs `program` inside namespace `k` (0: a, 1: b).
    pub fn command(&self, k: usize, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.names[k]]).arg(program);
        c
    }

    /// Cuts (false) or restores (true) the link between the two, at b's end.
    pub fn set_link(&self, up: bool) -> Result<(), String> {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.names[1], "link", "set", &self.veth[1], state])
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for ns in &self.names {
            let _ = ip(&["netns", "del", ns]);
        }
        // a pair that was made but not yet moved (a set-up that failed half-way)
        let _ = ip(&["link", "del", &self.veth[0]]);
    }
}
