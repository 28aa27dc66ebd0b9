"""Checks a run's run.mcap with an independent reader, Python's `mcap` package.

Usage: check_mcap.py DIR   (DIR holds run.mcap, timeseries.csv, summary.json and
scenario.toml, as `group_proc run --out DIR` writes them).

Checks the summary section and its indexes, the channel and schema list, that every
robot's pose channel has one message per tick, and that the poses (and the rest of the
robot's state) equal timeseries.csv to the last digit written. Prints one line per check
and a closing "N passed, N failed"; exits 1 on any failure.
"""

import csv
import hashlib
import json
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

from mcap.reader import make_reader

# the CSV's columns end in their unit (x1_m, v1_m_s, …)
UNITS = {"x": "m", "y": "m", "theta": "rad", "v": "m_s", "w": "rad_s", "e_R": "m"}

checks = {"passed": 0, "failed": 0}


def check(ok, what):
    checks["passed" if ok else "failed"] += 1
    print(("ok   " if ok else "FAIL ") + what)


def robot_ids(scenario):
    return sorted(r["id"] for r in scenario["robots"])


def main(folder):
    folder = Path(folder)
    scenario_text = (folder / "scenario.toml").read_bytes()
    scenario = tomllib.loads(scenario_text.decode())
    summary = json.loads((folder / "summary.json").read_text())
    with open(folder / "timeseries.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    ids = robot_ids(scenario)

    with open(folder / "run.mcap", "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        check(s is not None, "the file has a summary section")
        check(s.statistics is not None, "the summary has statistics")
        check(len(s.chunk_indexes) > 0, f"the summary indexes {len(s.chunk_indexes)} chunks")
        check(
            all(len(c.message_index_offsets) > 0 for c in s.chunk_indexes),
            "every chunk has message indexes",
        )
        check(
            sum(c.message_end_time >= c.message_start_time for c in s.chunk_indexes)
            == len(s.chunk_indexes),
            "chunk time ranges are ordered",
        )
        check(
            {a.name for a in s.attachment_indexes} >= {"scenario.toml", "summary.json"},
            "the attachments are indexed",
        )
        check(
            {m.name for m in s.metadata_indexes} >= {"provenance", "run"},
            "the metadata records are indexed",
        )

        # channels and schemas
        topics = {c.topic: c for c in s.channels.values()}
        expected = {"/plant", "/plant/timing", "/metrics", "/tf", "/scene", "/events"}
        for i in ids:
            expected |= {f"/robot{i}/{leaf}" for leaf in
                         ("pose", "slot", "reference", "state", "telemetry")}
        check(set(topics) == expected, f"the channels are the {len(expected)} expected")
        schema_of = {t: s.schemas[c.schema_id].name for t, c in topics.items()}
        wanted = {"/tf": "foxglove.FrameTransforms", "/scene": "foxglove.SceneUpdate",
                  "/events": "foxglove.Log"}
        for i in ids:
            for leaf in ("pose", "slot", "reference"):
                wanted[f"/robot{i}/{leaf}"] = "foxglove.PoseInFrame"
        check(all(schema_of.get(t) == n for t, n in wanted.items()),
              "poses, transforms, scene and events use Foxglove's well-known schemas")
        check(all(c.message_encoding == "json" for c in topics.values())
              and all(sc.encoding == "jsonschema" for sc in s.schemas.values()),
              "every channel is JSON with a JSON schema")
        check(all(json.loads(sc.data)["type"] == "object" for sc in s.schemas.values()),
              "every schema parses as a JSON object schema")

        # header, provenance, attachments
        header = reader.get_header()
        check(header.library.startswith("group_proc "), f"header library: {header.library}")
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        prov = meta.get("provenance", {})
        check(prov.get("version") == summary["provenance"]["version"]
              and prov.get("git_commit") == summary["provenance"]["git_commit"]
              and json.loads(prov.get("command_line", "[]"))
              == summary["provenance"]["command_line"],
              "the MCAP provenance is summary.json's")
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        check(attachments.get("scenario.toml") == scenario_text,
              "the embedded scenario is scenario.toml")
        check(prov.get("scenario_sha256") == hashlib.sha256(scenario_text).hexdigest(),
              "the scenario hash is SHA-256 of scenario.toml")

        # messages: counted, and the state compared with the CSV
        counts = defaultdict(int)
        state = defaultdict(dict)
        poses = defaultdict(dict)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            counts[channel.topic] += 1
            for i in ids:
                if channel.topic == f"/robot{i}/pose":
                    poses[i][message.log_time] = json.loads(message.data)
                elif channel.topic == f"/robot{i}/state":
                    state[i][message.log_time] = json.loads(message.data)
        stats = {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}
        check(dict(counts) == stats, "the statistics count every channel's messages")
        check(sum(counts.values()) == s.statistics.message_count,
              f"{s.statistics.message_count} messages in all")
        events = [e["kind"] for e in summary["events"]]
        check(counts["/events"] == 1 + len(events),
              f"/events has the opening message and the {len(events)} events of summary.json")
        ticks = summary["ticks"]
        check(len(rows) == ticks, f"timeseries.csv has {ticks} rows")
        for i in ids:
            check(counts[f"/robot{i}/pose"] == ticks,
                  f"/robot{i}/pose has one message per tick ({counts[f'/robot{i}/pose']})")

        dt = scenario["dt_s"]
        mismatches = []
        for row in rows:
            tick = round(float(row["t_s"]) / dt)
            log_time = round(tick * dt * 1e9)
            for i in ids:
                pose = poses[i].get(log_time)
                st = state[i].get(log_time)
                if pose is None or st is None:
                    mismatches.append(f"robot {i} tick {tick}: no message")
                    continue
                got = {
                    "x": pose["pose"]["position"]["x"],
                    "y": pose["pose"]["position"]["y"],
                    "theta": st["theta"],
                    "v": st["v"],
                    "w": st["omega"],
                    "e_R": st["tracking_error_m"],
                }
                for col, value in got.items():
                    # both sides are shortest round-trip decimal forms of one f64
                    name = f"{col}{i}_{UNITS[col]}"
                    if float(row[name]) != value:
                        mismatches.append(f"robot {i} tick {tick} {col}: csv {row[name]}"
                                          f" mcap {value!r}")
                if st["x"] != pose["pose"]["position"]["x"] or st["y"] != pose["pose"]["position"]["y"]:
                    mismatches.append(f"robot {i} tick {tick}: state and pose differ")
        check(not mismatches, f"poses equal timeseries.csv in all {len(rows)} rows"
              + (f" — first of {len(mismatches)}: {mismatches[0]}" if mismatches else ""))

    print(f"{checks['passed']} passed, {checks['failed']} failed")
    return 1 if checks["failed"] else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
