"""Writes the LeRobotDataset v3.0 fixtures of tests/fixtures/ with lerobot's own API.

The files are what the real producer writes (`LeRobotDataset.create`, `add_frame`,
`save_episode`, `finalize`), so `foresight dataset import --from lerobot` is tested against them
and not against our reading of the format. Run once by hand; CI never installs lerobot (the
package pulls torch, about 8 GB):

    python3 -m venv /tmp/lerobotenv && /tmp/lerobotenv/bin/pip install lerobot==0.4.4
    /tmp/lerobotenv/bin/python examples/python/make_lerobot_fixture.py tests/fixtures

Two datasets, 10 fps, two tasks, values that a test can name exactly (every value is a small
multiple of 1/8, exact in float32):

- `lerobot-v3-basic`: 4 episodes of lengths 5, 7, 6, 4; `observation.state` float32[4]
  = [episode, frame, frame / 2, -1]; `action` float32[3] = [frame / 8, 2 * episode, 1.5];
  one image feature, `observation.images.cam` (8x8 RGB, stored in the parquet), which the
  importer reports and skips. No stage column: the episodes import unlabeled.
- `lerobot-v3-success`: 3 episodes of lengths 6, 5, 8, the same state and action, plus
  `next.success` bool[1] (true from frame 3 on in episode 0, never in episode 1, from frame 5
  on in episode 2): stage events for one stage.
"""

import shutil
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

TASKS = ["pick up the red cube", "open the drawer"]


def state(ep: int, t: int) -> np.ndarray:
    return np.array([ep, t, t / 2, -1.0], dtype=np.float32)


def action(ep: int, t: int) -> np.ndarray:
    return np.array([t / 8, 2.0 * ep, 1.5], dtype=np.float32)


def vector(names: list[str]) -> dict:
    return {"dtype": "float32", "shape": (len(names),), "names": names}


def make(root: Path, lengths: list[int], image: bool, success_from: list[int | None] | None):
    features = {
        "observation.state": vector(["x", "y", "z", "gripper"]),
        "action": vector(["dx", "dy", "grip"]),
    }
    if image:
        features["observation.images.cam"] = {
            "dtype": "image",
            "shape": (8, 8, 3),
            "names": ["height", "width", "channels"],
        }
    if success_from is not None:
        features["next.success"] = {"dtype": "bool", "shape": (1,), "names": None}
    if root.exists():
        shutil.rmtree(root)
    ds = LeRobotDataset.create(
        repo_id=f"foresight/{root.name}",
        fps=10,
        features=features,
        root=root,
        robot_type="fixture_arm",
        use_videos=False,
    )
    for ep, n in enumerate(lengths):
        for t in range(n):
            frame = {
                "observation.state": state(ep, t),
                "action": action(ep, t),
                "task": TASKS[ep % 2],
            }
            if image:
                frame["observation.images.cam"] = np.full((8, 8, 3), 16 * ep + t, dtype=np.uint8)
            if success_from is not None:
                first = success_from[ep]
                frame["next.success"] = np.array([first is not None and t >= first], dtype=bool)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    print(f"{root}: {ds.meta.total_episodes} episodes, {ds.meta.total_frames} frames")


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures")
    make(out / "lerobot-v3-basic", [5, 7, 6, 4], image=True, success_from=None)
    make(out / "lerobot-v3-success", [6, 5, 8], image=False, success_from=[3, None, 5])


if __name__ == "__main__":
    main()
