"""Your robot's simulator as a gymnasium environment, for examples/python/gym_env.py
(docs/byo.md): a planar arm with the interface of tests/fixtures/lerobot-v3-success, the
LeRobotDataset the walk-through imports (observation [x, y, z, gripper], action [dx, dy, grip]).

    python examples/python/gym_env.py --import examples/python/byo_arm_env.py --env ByoArm-v0 \
        --env-kwargs '{"task": "pick"}' --task pick_up_the_red_cube --name arm-pick

Replace the dynamics with your simulator's; keep Box spaces, a seeded reset and
`info["is_success"]`, and register it under an id of your own.
"""
import gymnasium as gym
import numpy as np


class ByoArm(gym.Env):
    """`task="pick"`: close the gripper within 5 cm of the cube; `task="drawer"`: pull the
    handle (x) past 0.5 with the gripper closed. Actions in [-1, 1]: 1 moves 5 cm a step; grip > 0
    closes the gripper."""

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, task="pick"):
        if task not in ("pick", "drawer"):
            raise ValueError(f"task is `pick` or `drawer`, not `{task}`")
        self.task = task
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    def _obs(self):
        return np.array([*self.pos, 0.0, self.gripper], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.3, 0.3, 2)
        self.cube = self.np_random.uniform(-0.3, 0.3, 2)
        self.gripper = -1.0
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.05 * np.asarray(action[:2], np.float64), -1.0, 1.0)
        self.gripper = 1.0 if action[2] > 0 else -1.0
        if self.task == "pick":
            success = self.gripper > 0 and np.linalg.norm(self.pos - self.cube) < 0.05
        else:
            success = self.gripper > 0 and self.pos[0] > 0.5
        return self._obs(), 0.0, False, False, {"is_success": bool(success)}


gym.register("ByoArm-v0", entry_point=ByoArm, max_episode_steps=40)
