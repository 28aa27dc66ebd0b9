//! `run --foxglove`: a WebSocket client speaking the Foxglove protocol sees every channel.

use integration::{group_proc, Progress};
use std::collections::{BTreeMap, BTreeSet};
use std::net::TcpStream;
use std::process::Stdio;
use std::time::Duration;
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

/// How long the test waits for anything before it fails.
const DEADLINE: Duration = Duration::from_secs(60);

/// The address the run prints: `group_proc: live view on ws://127.0.0.1:PORT …`.
fn served_address(progress: &mut Progress) -> String {
    loop {
        let line = progress
            .next_line_within(DEADLINE)
            .unwrap_or_else(|| panic!("no live-view line: {:?}", progress.lines));
        if let Some(rest) = line.split("live view on ws://").nth(1) {
            return rest
                .split_whitespace()
                .next()
                .unwrap_or_default()
                .to_owned();
        }
    }
}

fn connect(addr: &str) -> WebSocket<TcpStream> {
    let stream = TcpStream::connect(addr).expect("connect to the live view");
    stream
        .set_read_timeout(Some(DEADLINE))
        .expect("read timeout");
    let mut request = format!("ws://{addr}/")
        .into_client_request()
        .expect("request");
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("header"),
    );
    tungstenite::client(request, stream)
        .expect("WebSocket handshake")
        .0
}

/// Reads until the server has advertised its channels: channel id → topic.
fn advertised(ws: &mut WebSocket<TcpStream>) -> BTreeMap<u64, String> {
    loop {
        let Message::Text(text) = ws.read().expect("read") else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
        if v["op"] == "advertise" {
            return v["channels"]
                .as_array()
                .expect("channels")
                .iter()
                .map(|c| {
                    (
                        c["id"].as_u64().expect("id"),
                        c["topic"].as_str().expect("topic").to_owned(),
                    )
                })
                .collect();
        }
    }
}

/// A lockstep run held by --foxglove-wait until the client has subscribed to every
/// channel: the client gets at least one message on each, the run exits 0, and the
/// port is free once it has.
#[test]
fn a_foxglove_client_gets_every_channel_and_the_port_is_free_after_the_run() {
    let mut child = group_proc()
        .args([
            "run",
            "--scenario",
            "paper-circle",
            "--until-s",
            "3",
            "--json",
            "--progress",
            "off",
            "--foxglove",
            "127.0.0.1:0",
            "--foxglove-wait",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start group_proc");
    let mut progress = Progress::new(child.stderr.take().expect("stderr"));
    let addr = served_address(&mut progress);
    let mut ws = connect(&addr);
    let channels = advertised(&mut ws);
    assert_eq!(channels.len(), 6 + 3 * 5, "{channels:?}");
    // subscription id = channel id
    let subscriptions: Vec<serde_json::Value> = channels
        .keys()
        .map(|id| serde_json::json!({ "id": id, "channelId": id }))
        .collect();
    let subscribe = serde_json::json!({ "op": "subscribe", "subscriptions": subscriptions });
    ws.send(Message::text(subscribe.to_string()))
        .expect("subscribe");
    let mut heard = BTreeSet::new();
    while heard.len() < channels.len() {
        match ws.read() {
            Ok(Message::Binary(b)) if b.first() == Some(&1) && b.len() >= 13 => {
                let id = u32::from_le_bytes([b[1], b[2], b[3], b[4]]) as u64;
                assert!(channels.contains_key(&id), "unknown subscription {id}");
                serde_json::from_slice::<serde_json::Value>(&b[13..])
                    .unwrap_or_else(|e| panic!("{}: not JSON: {e}", channels[&id]));
                heard.insert(id);
            }
            Ok(_) => {}
            Err(e) => {
                let missing: Vec<&String> = channels
                    .iter()
                    .filter(|(id, _)| !heard.contains(id))
                    .map(|(_, t)| t)
                    .collect();
                panic!("the connection ended ({e}) before a message on {missing:?}");
            }
        }
    }
    let status = child.wait().expect("wait for the run");
    assert!(status.success(), "{status:?}: {:?}", progress.rest());
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().expect("stdout"), &mut stdout)
        .expect("read stdout");
    assert_eq!(integration::summary(stdout.as_bytes())["ticks"], 300);
    // the server is gone with the run: its port can be bound again
    std::net::TcpListener::bind(&addr).unwrap_or_else(|e| panic!("{addr} still taken: {e}"));
}
