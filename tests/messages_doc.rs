//! `docs/messages.md` against the payloads themselves: every payload's type name and
//! size, and every field's offset and type, as `#[repr(C)]` lays them out here. A doc
//! that disagrees fails with the table it should have.

use shared_types::messages::*;
use std::mem::{offset_of, size_of};

const DOC: &str = include_str!("../docs/messages.md");

/// (payload, type name, size, [(offset, field, type)]).
type Layout = (
    &'static str,
    &'static str,
    usize,
    Vec<(usize, &'static str, &'static str)>,
);

macro_rules! layout {
    ($t:ident, $name:literal, [$($f:ident : $ty:literal),* $(,)?]) => {
        (
            stringify!($t),
            $name,
            size_of::<$t>(),
            vec![$((offset_of!($t, $f), stringify!($f), $ty)),*],
        )
    };
}

fn layouts() -> Vec<Layout> {
    vec![
        layout!(PlantState, "formation::PlantState", [
            tick: "u64", t_s: "f64", robot: "u32", flags: "u32", x: "f64", y: "f64",
            theta: "f64", v: "f64", omega: "f64",
        ]),
        layout!(VelocityCommand, "formation::VelocityCommand", [
            tick: "u64", robot: "u32", flags: "u32", u_v: "f64", u_w: "f64", sent_ns: "u64",
        ]),
        layout!(PeerHeader, "formation::PeerHeader", [
            tick: "u64", from: "u32", flags: "u32", clock_s: "f64", tau_s: "f64",
            offset_s: "f64", xi: "[f64; 3]", xi_dot: "[f64; 3]", e: "[f64; 2]",
            lambda_s: "f64", lambda_dot: "f64", echoes: "u32", errors: "u32",
        ]),
        layout!(PeerEntry, "formation::PeerEntry", [
            robot: "u32", reserved: "u32", stamp_s: "f64", value: "f64",
        ]),
        layout!(TelemetryHeader, "formation::TelemetryHeader", [
            tick: "u64", robot: "u32", flags: "u32", clock_s: "f64", tau_s: "f64",
            lambda_s: "f64", x_ref: "f64", y_ref: "f64", theta_ref: "f64", u_kv: "f64",
            u_kw: "f64", u_v: "f64", u_w: "f64", xi: "[f64; 3]", slot: "[f64; 2]",
            sigma_hat: "[f64; 4]", rejected_messages: "u64", links_alive: "u64",
            link_entries: "u32", reserved: "u32",
        ]),
        layout!(LinkStats, "formation::LinkStats", [
            from: "u32", sent: "u32", dropped: "u32", reserved: "u32", age_max_s: "f64",
        ]),
        layout!(PlantHeader, "formation::PlantHeader", [
            tick: "u64", t_s: "f64", robots: "u32", stalls: "u32",
            rejected_commands: "u64", deadline_misses: "u64", cycle_p50_us: "f64",
            cycle_p99_us: "f64", cycle_max_us: "f64", published_ns: "u64",
        ]),
        layout!(PlantRobotRecord, "formation::PlantRobotRecord", [
            flags: "u32", incarnation: "u32", x: "f64", y: "f64", theta: "f64", v: "f64",
            omega: "f64",
        ]),
        layout!(ControlMessage, "formation::ControlMessage", [
            kind: "u32", robot: "u32", tick: "u64",
        ]),
        layout!(RecordAck, "formation::RecordAck", [rows: "u64"]),
        layout!(BridgeStatus, "formation::BridgeStatus", [
            hosts: "u32", reserved: "u32", entries: "[BridgeHostStatus; 8]",
        ]),
        layout!(BridgeHostStatus, "formation::BridgeHostStatus", [
            up: "u32", downs: "u32", frames_in: "u64", frames_out: "u64", rejected: "u64",
            stale: "u64", lost: "u64", oneway_p50_us: "f64", oneway_p99_us: "f64", cycle_p50_us: "f64",
            cycle_p99_us: "f64",
        ]),
    ]
}

/// The section of the doc about payload `name`: from its heading to the next.
fn section(name: &str) -> Option<&'static str> {
    let head = format!("### `{name}`");
    let start = DOC.find(&head)?;
    let rest = &DOC[start + head.len()..];
    Some(&rest[..rest.find("\n### ").unwrap_or(rest.len())])
}

#[test]
fn the_message_doc_gives_every_payloads_true_layout() {
    let mut wrong = Vec::new();
    for (name, type_name, size, fields) in layouts() {
        let Some(text) = section(name) else {
            wrong.push(format!("no section ### `{name}`"));
            continue;
        };
        let title = format!("`{type_name}`, {size} bytes");
        if !text.contains(&title) {
            wrong.push(format!("{name}: should say {title}"));
        }
        for (offset, field, ty) in fields {
            let row = format!("| {offset} | `{field}` | `{ty}` |");
            if !text.contains(&row) {
                wrong.push(format!("{name}: missing row {row}"));
            }
        }
    }
    assert!(wrong.is_empty(), "docs/messages.md:\n{}", wrong.join("\n"));
}
