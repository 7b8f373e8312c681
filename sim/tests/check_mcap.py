#!/usr/bin/env python3
"""Read foresight episode MCAP files with the official Python reader (PyPI `mcap`).

usage: check_mcap.py FILE_OR_DIR...

For each file: opens it with mcap.reader.make_reader, checks the summary, that every channel
has a jsonschema schema and json messages, decodes every message as JSON, and checks that the
meta message's counts match the messages on /foresight/step and /foresight/stage_event and that
log times are step / control_hz. Prints one line per file and exits non-zero on any problem.
"""
import json
import pathlib
import sys

from mcap.reader import make_reader


def check(path: pathlib.Path) -> str:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema", schema.encoding
            json.loads(schema.data)
            assert ch.message_encoding == "json", ch.message_encoding
        meta = None
        steps = events = 0
        hz = None
        for schema, channel, message in reader.iter_messages():
            body = json.loads(message.data)
            if channel.topic == "/foresight/meta":
                meta = body
                hz = body["control_hz"]
            elif channel.topic == "/foresight/step":
                assert body["step"] == steps, (body["step"], steps)
                want = round(body["step"] * 1e9 / hz)
                assert message.log_time == want, (message.log_time, want)
                assert len(body["action"]) == 10
                steps += 1
            elif channel.topic == "/foresight/stage_event":
                assert body["kind"] in ("entered", "partial", "completed", "failed")
                events += 1
        assert meta is not None, "no meta message"
        assert meta["num_steps"] == steps, (meta["num_steps"], steps)
        assert meta["num_stage_events"] == events, (meta["num_stage_events"], events)
        return f"{meta['id']}: {steps} steps, {events} stage events, source {meta['source']['kind']}"


def main() -> int:
    files = []
    for arg in sys.argv[1:]:
        p = pathlib.Path(arg)
        files.extend(sorted(p.rglob("*.mcap")) if p.is_dir() else [p])
    if not files:
        print("no files", file=sys.stderr)
        return 2
    bad = 0
    for p in files:
        try:
            print(f"ok   {p}: {check(p)}")
        except Exception as e:  # noqa: BLE001 - report every file
            bad += 1
            print(f"FAIL {p}: {type(e).__name__}: {e}")
    print(f"{len(files) - bad}/{len(files)} files read by mcap {__import__('importlib.metadata').metadata.version('mcap')}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
