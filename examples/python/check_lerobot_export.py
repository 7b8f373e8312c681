"""Opens a dataset written by `foresight dataset export --to lerobot` with lerobot's own
`LeRobotDataset` and checks it frame by frame.

    /tmp/lerobotenv/bin/python examples/python/check_lerobot_export.py EXPORT [--like ORIGINAL]
        [--episodes N --frames N --tasks "task a" "task b"]

Checks, with the official loader (lerobot 0.4.4, codebase v3.0):
- the dataset opens; num_episodes, num_frames and the task strings are as expected;
- every frame: `observation.state` and `action` are float32 vectors of the info.json shapes,
  `task` resolves to a string of meta/tasks.parquet, frame_index counts 0..length within its
  episode, timestamp = frame_index / fps, `index` is the global frame number;
- with delta_timestamps (`action` at t and t + 1/fps) the padding flag is set exactly on each
  episode's last frame, so the episode ranges of meta/episodes are right;
- with --like ORIGINAL (a dataset written by lerobot itself): the two hold the same episodes
  (matched by task and values, in any order) with equal state, action and task per frame.
Exits non-zero on the first mismatch. CI cannot run it (lerobot pulls torch, about 8 GB).
"""

import argparse
import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def load(root: str, **kw) -> LeRobotDataset:
    return LeRobotDataset(repo_id="foresight/check", root=root, **kw)


def episodes_of(ds: LeRobotDataset) -> dict:
    """Per episode index: (task, states, actions), in frame order."""
    out: dict = {}
    for i in range(len(ds)):
        f = ds[i]
        e = int(f["episode_index"])
        task, states, actions = out.setdefault(e, (f["task"], [], []))
        assert f["task"] == task, f"episode {e} changes task at frame {i}"
        states.append(f["observation.state"].numpy())
        actions.append(f["action"].numpy())
    return out


def key(ep) -> tuple:
    task, states, actions = ep
    return (task, np.stack(states).tobytes(), np.stack(actions).tobytes())


def fail(msg: str) -> None:
    print(f"FAIL: {msg}")
    sys.exit(1)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("export")
    p.add_argument("--like")
    p.add_argument("--episodes", type=int)
    p.add_argument("--frames", type=int)
    p.add_argument("--tasks", nargs="+")
    a = p.parse_args()

    ds = load(a.export)
    meta = ds.meta
    tasks = sorted(meta.tasks.index)
    print(f"{a.export}: {ds.num_episodes} episodes, {ds.num_frames} frames, fps {ds.fps}, tasks {tasks}")
    if a.episodes is not None and ds.num_episodes != a.episodes:
        fail(f"{ds.num_episodes} episodes, expected {a.episodes}")
    if a.frames is not None and ds.num_frames != a.frames:
        fail(f"{ds.num_frames} frames, expected {a.frames}")
    if a.tasks is not None and tasks != sorted(a.tasks):
        fail(f"tasks {tasks}, expected {sorted(a.tasks)}")

    shapes = {k: tuple(v["shape"]) for k, v in meta.features.items()}
    expected_frame = {}
    for i in range(len(ds)):
        f = ds[i]
        e = int(f["episode_index"])
        for k in ("observation.state", "action"):
            if tuple(f[k].shape) != shapes[k] or str(f[k].dtype) != "torch.float32":
                fail(f"frame {i}: {k} is {f[k].dtype} {tuple(f[k].shape)}, expected float32 {shapes[k]}")
        if f["task"] not in tasks:
            fail(f"frame {i}: task {f['task']!r} not in meta/tasks.parquet")
        t = expected_frame.get(e, 0)
        if int(f["frame_index"]) != t:
            fail(f"frame {i}: frame_index {int(f['frame_index'])}, expected {t}")
        if abs(float(f["timestamp"]) - t / ds.fps) > 1e-6:
            fail(f"frame {i}: timestamp {float(f['timestamp'])}, expected {t / ds.fps}")
        if int(f["index"]) != i:
            fail(f"frame {i}: index {int(f['index'])}")
        expected_frame[e] = t + 1
    lengths = [int(x) for x in meta.episodes["length"]]
    if [expected_frame[e] for e in sorted(expected_frame)] != lengths:
        fail(f"episode lengths {expected_frame} differ from meta/episodes {lengths}")

    dt = load(a.export, delta_timestamps={"action": [0.0, 1.0 / ds.fps]})
    last = set(np.cumsum(lengths) - 1)
    for i in range(len(dt)):
        pad = bool(dt[i]["action_is_pad"][1])
        if pad != (i in last):
            fail(f"frame {i}: action_is_pad[1] = {pad}, but the episode {'ends' if i in last else 'goes on'} there")
    print(f"  every frame checked; episode ranges right under delta_timestamps ({len(lengths)} episodes)")

    if a.like:
        ours = sorted(key(e) for e in episodes_of(ds).values())
        theirs = sorted(key(e) for e in episodes_of(load(a.like)).values())
        if ours != theirs:
            fail(f"episodes differ from {a.like}")
        print(f"  same episodes, states, actions and tasks as {a.like}")
    print("OK")


if __name__ == "__main__":
    main()
