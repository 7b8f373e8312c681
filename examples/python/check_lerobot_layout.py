"""Checks a dataset written by `foresight dataset export --to lerobot` against the LeRobotDataset
v3.0 layout with pyarrow alone (no lerobot, no torch), and optionally against the dataset it was
imported from.

    python examples/python/check_lerobot_layout.py EXPORT [--like ORIGINAL]

Checks:
- meta/info.json: codebase_version v3.0, fps, `observation.state` and `action` float32 features
  with their shapes, total_episodes / total_frames / total_tasks equal to what the files hold;
- data/chunk-*/file-*.parquet: the columns of the features and the index columns; `index` is
  0..N-1 in order, `frame_index` counts 0..length-1 within each episode, timestamp =
  frame_index / fps, `task_index` resolves in meta/tasks.parquet;
- meta/episodes/chunk-*/file-*.parquet: one row per episode with its length, its
  dataset_from_index / dataset_to_index range in the data and its task;
- with --like ORIGINAL (a dataset lerobot itself wrote): the same episodes (matched by task and
  values, in any order) with equal state and action in every frame.
Prints one summary line; exits non-zero on the first mismatch. The official loader's own check
(lerobot pulls torch, about 8 GB) is examples/python/check_lerobot_export.py.
"""

import argparse
import glob
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def fail(msg: str) -> None:
    print(f"FAIL: {msg}")
    sys.exit(1)


def table(root: Path, pattern: str):
    files = sorted(glob.glob(str(root / pattern)))
    if not files:
        fail(f"no file matches {pattern} in {root}")
    tables = [pq.read_table(f) for f in files]
    cols = tables[0].column_names
    rows = {c: [] for c in cols}
    for t in tables:
        if t.column_names != cols:
            fail(f"{pattern}: files with different columns ({t.column_names} against {cols})")
        for c in cols:
            rows[c].extend(t.column(c).to_pylist())
    return rows, len(files)


def tasks_of(root: Path) -> dict:
    t = pq.read_table(root / "meta/tasks.parquet")
    cols = t.column_names
    if "task_index" not in cols:
        fail(f"meta/tasks.parquet has no task_index column ({cols})")
    # The task string is the pandas index lerobot writes (a column named `task` or `__index_level_0__`).
    name = "task" if "task" in cols else next((c for c in cols if c != "task_index"), None)
    if name is None:
        fail(f"meta/tasks.parquet has no task string column ({cols})")
    return dict(zip(t.column("task_index").to_pylist(), t.column(name).to_pylist()))


def episodes(root: Path) -> tuple[list, dict]:
    """Per episode (task, states, actions) in data order, and the checked counts."""
    info = json.loads((root / "meta/info.json").read_text())
    if info.get("codebase_version") != "v3.0":
        fail(f"codebase_version is {info.get('codebase_version')!r}, not 'v3.0'")
    fps = info["fps"]
    feats = info["features"]
    for key in ("observation.state", "action"):
        if key not in feats:
            fail(f"meta/info.json has no feature {key}")
        if feats[key]["dtype"] != "float32":
            fail(f"{key} has dtype {feats[key]['dtype']}, not float32")
    data, nfiles = table(root, "data/chunk-*/file-*.parquet")
    for c in ("observation.state", "action", "timestamp", "frame_index", "episode_index", "index", "task_index"):
        if c not in data:
            fail(f"the data files have no column {c} ({list(data)})")
    n = len(data["index"])
    if data["index"] != list(range(n)):
        fail("`index` is not 0..N-1 in order")
    for key in ("observation.state", "action"):
        shape = feats[key]["shape"]
        for i, v in enumerate(data[key]):
            if [len(v)] != list(shape):
                fail(f"frame {i}: {key} has {len(v)} values, info.json says {shape}")
    tasks = tasks_of(root)
    eps, order = {}, []
    for i in range(n):
        e = data["episode_index"][i]
        if e not in eps:
            eps[e] = []
            order.append(e)
        eps[e].append(i)
    out = []
    for e in order:
        rows = eps[e]
        if rows != list(range(rows[0], rows[0] + len(rows))):
            fail(f"episode {e}: its frames are not contiguous")
        for k, i in enumerate(rows):
            if data["frame_index"][i] != k:
                fail(f"episode {e} frame {k}: frame_index is {data['frame_index'][i]}")
            if abs(data["timestamp"][i] - k / fps) > 1e-4:
                fail(f"episode {e} frame {k}: timestamp {data['timestamp'][i]}, not {k / fps}")
            if data["task_index"][i] not in tasks:
                fail(f"episode {e} frame {k}: task_index {data['task_index'][i]} is not in meta/tasks.parquet")
        task = tasks[data["task_index"][rows[0]]]
        states = np.asarray([data["observation.state"][i] for i in rows], np.float32)
        actions = np.asarray([data["action"][i] for i in rows], np.float32)
        out.append((e, task, rows[0], len(rows), states, actions))
    meta, _ = table(root, "meta/episodes/chunk-*/file-*.parquet")
    for c in ("episode_index", "length", "dataset_from_index", "dataset_to_index", "tasks"):
        if c not in meta:
            fail(f"meta/episodes has no column {c} ({list(meta)})")
    by_index = {e: i for i, e in enumerate(meta["episode_index"])}
    for e, task, start, length, _, _ in out:
        if e not in by_index:
            fail(f"episode {e} is in the data but not in meta/episodes")
        r = by_index[e]
        if (meta["length"][r], meta["dataset_from_index"][r], meta["dataset_to_index"][r]) != (length, start, start + length):
            fail(f"episode {e}: meta/episodes says length {meta['length'][r]}, range "
                 f"{meta['dataset_from_index'][r]}..{meta['dataset_to_index'][r]}; the data has {length} from {start}")
        if task not in meta["tasks"][r]:
            fail(f"episode {e}: meta/episodes lists tasks {meta['tasks'][r]}, its frames say {task!r}")
    for key, want in (("total_episodes", len(out)), ("total_frames", n), ("total_tasks", len(tasks))):
        if info.get(key) != want:
            fail(f"meta/info.json {key} is {info.get(key)}, the files hold {want}")
    return out, {"episodes": len(out), "frames": n, "tasks": len(tasks), "data files": nfiles}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("export")
    ap.add_argument("--like", help="the LeRobotDataset the export was imported from")
    args = ap.parse_args()
    mine, counts = episodes(Path(args.export))
    line = f"{args.export}: LeRobotDataset v3.0 layout ok: " + ", ".join(f"{v} {k}" for k, v in counts.items())
    if args.like:
        theirs, _ = episodes(Path(args.like))

        def key(ep):
            return (ep[1], ep[4].tobytes(), ep[5].tobytes())

        a = sorted(key(e) for e in mine)
        b = sorted(key(e) for e in theirs)
        if len(a) != len(b):
            fail(f"{len(a)} episodes exported, {len(b)} in {args.like}")
        for x, y in zip(a, b):
            if x != y:
                fail(f"an episode of task {x[0]!r} differs from {args.like}'s (state or action values)")
        line += f"; state, action and task of every frame equal to {args.like}'s"
    print(line)


if __name__ == "__main__":
    main()
