"""A foreign Zenoh peer: Python's eclipse-zenoh, not the runtime's own Zenoh code.

Asks agent b for a launch, as an attacker on the network would, and says what came of
it. Used by tests/hosts.rs; runs on its own too:

    foreign_peer.py ENDPOINT CA_CRT REQUEST_FILE SECONDS [CERT KEY]

ENDPOINT is the agent's (tls/<address>:<port>), CA_CRT the run CA's certificate (the
peer checks the agent's), REQUEST_FILE the launch request to send, SECONDS how long to
keep asking; CERT and KEY, if given, are the client certificate the peer shows (without
them it shows none). Prints one line per answer ("answer ok TEXT" or "answer err TEXT"),
then "peers N" (the sessions it has) and "answers N"; exit code 0.
"""

import json
import sys
import time

import zenoh


def config(endpoint, ca, cert):
    c = zenoh.Config()
    for key, value in [
        ("mode", '"peer"'),
        ("connect/endpoints", json.dumps([endpoint])),
        ("scouting/multicast/enabled", "false"),
        ("scouting/gossip/enabled", "false"),
        ("transport/link/tls/root_ca_certificate", json.dumps(ca)),
        ("transport/link/tls/verify_name_on_connect", "false"),
        ("connect/timeout_ms", "-1"),
        ("connect/exit_on_failure", "false"),
    ]:
        c.insert_json5(key, value)
    if cert:
        crt, key = cert
        c.insert_json5("transport/link/tls/enable_mtls", "true")
        c.insert_json5("transport/link/tls/connect_certificate", json.dumps(crt))
        c.insert_json5("transport/link/tls/connect_private_key", json.dumps(key))
    return c


def main():
    endpoint, ca, request_file, seconds = sys.argv[1:5]
    cert = sys.argv[5:7]
    with open(request_file, "rb") as f:
        request = f.read()
    session = zenoh.open(config(endpoint, ca, cert))
    answers = 0
    until = time.monotonic() + float(seconds)
    while answers == 0 and time.monotonic() < until:
        for reply in session.get("formation/agent/b", payload=request, timeout=1.0):
            answers += 1
            if reply.ok is not None:
                print("answer ok", reply.ok.payload.to_string(), flush=True)
            else:
                print("answer err", reply.err.payload.to_string(), flush=True)
        if answers == 0:
            time.sleep(0.2)
    print("peers", len(list(session.info.peers_zid())), flush=True)
    print("answers", answers, flush=True)
    session.close()


if __name__ == "__main__":
    main()
