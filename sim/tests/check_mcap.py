#!/usr/bin/env python3
"""Read foresight episode MCAP files with the official Python reader (PyPI `mcap`, `jsonschema`).

usage: check_mcap.py FILE_OR_DIR...

For each file: opens it with mcap.reader.make_reader, checks the summary, that every channel
has a jsonschema schema and json messages, decodes every message as JSON and validates it
against its channel's JSON Schema, and checks that the meta message's counts match the messages
on /foresight/step and /foresight/stage_event and that log times are step / control_hz. The
Foxglove 3D topics (/foresight/scene: foxglove.SceneUpdate, /foresight/tf:
foxglove.FrameTransforms) are either both absent or hold one message per step at the step's log
time. Prints one line per file and exits non-zero on any problem.
"""
import json
import pathlib
import sys

import jsonschema
from mcap.reader import make_reader

SCENE_TOPICS = {"/foresight/scene": "foxglove.SceneUpdate", "/foresight/tf": "foxglove.FrameTransforms"}


def check(path: pathlib.Path) -> str:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        validators = {}
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema", schema.encoding
            js = json.loads(schema.data)
            jsonschema.validators.validator_for(js).check_schema(js)
            validators[ch.id] = jsonschema.validators.validator_for(js)(js)
            assert ch.message_encoding == "json", ch.message_encoding
            if ch.topic in SCENE_TOPICS:
                assert schema.name == SCENE_TOPICS[ch.topic], (ch.topic, schema.name)
        topics = {ch.topic for ch in summary.channels.values()}
        has_3d = "/foresight/scene" in topics
        assert has_3d == ("/foresight/tf" in topics), topics
        meta = None
        steps = events = 0
        hz = None
        step_times = []
        scene_times = {t: [] for t in SCENE_TOPICS}
        for schema, channel, message in reader.iter_messages():
            body = json.loads(message.data)
            validators[channel.id].validate(body)
            if channel.topic in SCENE_TOPICS:
                scene_times[channel.topic].append(message.log_time)
            if channel.topic == "/foresight/meta":
                meta = body
                hz = body["control_hz"]
            elif channel.topic == "/foresight/step":
                assert body["step"] == steps, (body["step"], steps)
                want = round(body["step"] * 1e9 / hz)
                assert message.log_time == want, (message.log_time, want)
                assert len(body["action"]) == 10
                step_times.append(message.log_time)
                steps += 1
            elif channel.topic == "/foresight/stage_event":
                assert body["kind"] in ("entered", "partial", "completed", "failed")
                events += 1
        assert meta is not None, "no meta message"
        assert meta["num_steps"] == steps, (meta["num_steps"], steps)
        assert meta["num_stage_events"] == events, (meta["num_stage_events"], events)
        if has_3d:
            for topic, times in scene_times.items():
                assert times == step_times, (topic, len(times), len(step_times))
        scene = ", 3d scene" if has_3d else ", no 3d scene"
        return f"{meta['id']}: {steps} steps, {events} stage events, source {meta['source']['kind']}{scene}"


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
