"""Serves a gymnasium environment to foresight over the env bridge (docs/env-bridge.md).

Any environment with a Box observation space and a Box action space: the actor (or
`foresight eval --env remote:NAME`) asks for `tasks`, `spec`, `reset` and `step` on
<namespace>/env/<name>/* and this program answers from `gymnasium.make(ENV_ID)`.

    pip install eclipse-zenoh gymnasium
    python examples/python/gym_env.py --env Pendulum-v1 --name pendulum --success-reward -0.5 \
        --router tcp/127.0.0.1:7447
    foresight eval --checkpoint RUN/checkpoints/latest --env remote:pendulum --router tcp/127.0.0.1:7447

What it does with the environment (docs/env-bridge.md#gymnasium-adapter):

- One task, named after the environment id (`--task` to rename it), with one stage, "success".
  The stage is entered at step 0 and completed at the first step where `info["is_success"]` is
  true, or, with `--success-reward R`, where the step's reward is at least R. The episode ends
  there (`--continue-after-success` keeps it going), when the environment terminates or
  truncates, or after `--max-steps` (default: the registration's `max_episode_steps`).
- Actions: foresight's policies act in [-1, 1] per dimension; each bounded dimension is mapped
  linearly onto the Box's [low, high] (an unbounded one is passed as it is) and clipped to the
  Box. Observations are the Box's values, flattened; `privileged` is [reward, success 0/1].
- Pacing: a step is applied no earlier than one control period after the previous one, the
  period from `--hz`, else `metadata["render_fps"]`, else the environment's `dt`; `--no-pace`
  steps as soon as asked (a simulator evaluated faster than real time).
- Deadline: `env.step` (and `env.reset`) must return within `--step-deadline-s` (default 1 s;
  keep it below the actor's `remote_timeout_s`, 10 s by default). A step that misses it is
  answered with an error naming the step number, the episode is over, and the next reset makes
  a fresh environment (the stuck call is abandoned, not waited for).
- Round trip: from sending an observation to receiving the next action (the network both ways
  plus the policy's inference, what a robot's control loop waits for), measured every step and
  printed per episode as p50/p99/max with the number of late actions (those that arrived after
  their control slot).
"""
import argparse
import importlib
import importlib.util
import json
import math
import os
import signal
import sys
import threading
import time

SCHEMA_VERSION = 1
STAGE = "success"


class BridgeError(Exception):
    """An error the caller is told about in an error reply."""


def import_module(spec):
    """Imports a module by name or a .py file by path (e.g. one that registers your own env)."""
    if spec.endswith(".py") or os.sep in spec:
        path = os.path.abspath(spec)
        if not os.path.exists(path):
            raise SystemExit(f"--import {spec}: no such file")
        name = os.path.splitext(os.path.basename(path))[0]
        mod_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(mod_spec)
        sys.modules[name] = module
        mod_spec.loader.exec_module(module)
        return module
    return importlib.import_module(spec)


def percentile(sorted_values, q):
    if not sorted_values:
        return float("nan")
    i = min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))
    return sorted_values[i]


def with_deadline(fn, deadline_s):
    """Runs fn() in a daemon thread; returns (True, result) or (False, None) past the deadline.
    An exception inside fn is raised here."""
    box = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as e:  # re-raised in the caller's thread
            box["error"] = e

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(deadline_s)
    if worker.is_alive():
        return False, None
    if "error" in box:
        raise box["error"]
    return True, box["value"]


class GymBridge:
    def __init__(self, a, gym, np):
        self.gym, self.np, self.a = gym, np, a
        self.kwargs = json.loads(a.env_kwargs) if a.env_kwargs else {}
        if not isinstance(self.kwargs, dict):
            raise SystemExit("--env-kwargs must be a JSON object, e.g. '{\"g\": 9.81}'")
        self.env = self.make()
        obs_space, act_space = self.env.observation_space, self.env.action_space
        Box = gym.spaces.Box
        for what, space in (("observation", obs_space), ("action", act_space)):
            if not isinstance(space, Box):
                raise SystemExit(
                    f"{a.env}: the {what} space is {space}, not a Box; this adapter serves "
                    "environments whose observation and action spaces are both Box (flatten or "
                    "wrap the environment first, e.g. gymnasium.wrappers.FlattenObservation)"
                )
        self.obs_dim = int(np.prod(obs_space.shape))
        self.action_dim = int(np.prod(act_space.shape))
        self.low = act_space.low.astype(np.float64).ravel()
        self.high = act_space.high.astype(np.float64).ravel()
        self.bounded = np.isfinite(self.low) & np.isfinite(self.high)
        self.task = a.task or a.env
        spec = self.env.spec
        self.max_steps = a.max_steps or (spec.max_episode_steps if spec else None)
        if not self.max_steps:
            raise SystemExit(f"{a.env} has no max_episode_steps: give --max-steps")
        self.hz = a.hz or self.env.metadata.get("render_fps")
        if not self.hz:
            dt = getattr(self.env.unwrapped, "dt", None)
            self.hz = 1.0 / dt if dt else None
        if not self.hz or self.hz <= 0:
            raise SystemExit(
                f"{a.env} declares no control rate (metadata['render_fps'] or dt): give --hz"
            )
        self.period = 0.0 if a.no_pace else 1.0 / self.hz
        self.spec = {
            "task": self.task,
            "instruction": a.instruction or f"{a.env}: succeed",
            "obs_dim": self.obs_dim,
            "action_dim": self.action_dim,
            "privileged_dim": 2,
            "control_hz": float(self.hz),
            "max_steps": int(self.max_steps),
            "stage_names": [STAGE],
        }
        self.t = 0  # steps taken in this episode
        self.ended = "no episode yet: reset first"  # why no step is possible, or None
        self.open = False  # an episode whose line is not printed yet
        self.stale_env = False  # a call missed its deadline: the next reset makes a fresh env
        self.lock = threading.Lock()
        self.saw_is_success = False
        self.episodes = 0
        self.all_rtt = []

    def make(self):
        return self.gym.make(self.a.env, **self.kwargs)

    def success_rule(self):
        if self.a.success_reward is not None:
            return f"reward >= {self.a.success_reward:g}"
        return "info['is_success']"

    # --- the bridge's operations -------------------------------------------------------------

    def observation(self, obs, reward, success):
        state = self.np.asarray(obs, dtype=self.np.float64).ravel()
        if state.size != self.obs_dim:
            raise BridgeError(f"the environment returned {state.size} observation values, its space has {self.obs_dim}")
        if not self.np.all(self.np.isfinite(state)):
            raise BridgeError(f"the environment returned a non-finite observation at step {self.t}")
        return {"state": state.tolist(), "privileged": [float(reward), 1.0 if success else 0.0]}

    def check_task(self, req):
        task = req.get("task", self.task)
        if task != self.task:
            raise BridgeError(f"this server serves task `{self.task}` only, not `{task}`")

    def reset(self, req):
        self.check_task(req)
        self.finish_episode()
        seed = int(req["seed"])
        if self.stale_env:
            # a call missed its deadline and may still be running inside the old environment:
            # this episode gets a fresh one
            self.env, self.stale_env = self.make(), False
        ok, out = with_deadline(lambda: self.env.reset(seed=seed), self.a.step_deadline_s)
        if not ok:
            self.ended, self.stale_env = "the last reset missed its deadline: reset again", True
            raise BridgeError(
                f"reset (seed {seed}) did not return within the {self.a.step_deadline_s:g} s deadline "
                "(--step-deadline-s)"
            )
        obs, _info = out
        self.t, self.ended, self.success_at, self.seed = 0, None, None, seed
        self.rtt, self.step_s, self.late, self.open = [], [], 0, True
        self.started = time.monotonic()
        self.last_step = self.started
        observation = self.observation(obs, 0.0, False)
        self.sent = time.monotonic()
        return {"observation": observation}

    def action(self, values):
        np = self.np
        try:
            a = np.asarray([float(x) for x in values], dtype=np.float64)
        except (TypeError, ValueError):
            raise BridgeError("`action` must be a list of numbers")
        if a.size != self.action_dim:
            raise BridgeError(f"action has {a.size} values, this environment takes {self.action_dim}")
        if not np.all(np.isfinite(a)):
            raise BridgeError(f"step {self.t}: the action holds a non-finite value")
        a = np.where(self.bounded, self.low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (self.high - self.low), a)
        a = np.clip(a, self.low, self.high)
        space = self.env.action_space
        return a.astype(space.dtype).reshape(space.shape)

    def step(self, req):
        received = time.monotonic()
        if self.ended:
            raise BridgeError(f"no episode to step: {self.ended}")
        action = self.action(req.get("action"))
        t = self.t
        self.rtt.append(received - self.sent)
        slot = self.last_step + self.period
        now = time.monotonic()
        if self.period > 0:
            if now < slot:
                time.sleep(slot - now)
            elif now > slot:
                self.late += 1
        begin = time.monotonic()
        self.last_step = begin
        ok, out = with_deadline(lambda: self.env.step(action), self.a.step_deadline_s)
        if not ok:
            self.ended = f"step {t} missed its deadline: reset to start another episode"
            self.stale_env = True
            self.finish_episode(note=f"ended at step {t}: env.step missed the deadline")
            raise BridgeError(
                f"step {t}: env.step did not return within the {self.a.step_deadline_s:g} s deadline "
                "(--step-deadline-s); the episode is over, reset to start another"
            )
        self.step_s.append(time.monotonic() - begin)
        obs, reward, terminated, truncated, info = out
        reward = float(reward)
        if "is_success" in info:
            self.saw_is_success = True
        if self.a.success_reward is not None:
            success = reward >= self.a.success_reward
        else:
            success = bool(info.get("is_success", False))
        events = []
        if t == 0:
            events.append({"step": 0, "stage": 0, "kind": "entered"})
        if success and self.success_at is None:
            self.success_at = t
            events.append({"step": t, "stage": 0, "kind": "completed"})
        self.t = t + 1
        done = bool(
            terminated
            or truncated
            or self.t >= self.max_steps
            or (self.success_at is not None and not self.a.continue_after_success)
        )
        observation = self.observation(obs, reward, success)
        if done:
            self.ended = f"the episode ended at step {t}: reset to start another"
            self.finish_episode()
        self.sent = time.monotonic()
        return {"observation": observation, "events": events, "done": done}

    def finish_episode(self, note=None):
        """Prints the episode's line once (at its end, or when a reset cuts it short)."""
        if not self.open:
            return
        self.open = False
        if self.t == 0:
            return  # reset again before any step: nothing to report
        self.episodes += 1
        self.all_rtt.extend(self.rtt)
        ms = lambda s: f"{s * 1e3:.2f}"  # noqa: E731
        rtt = sorted(self.rtt)
        steps = sorted(self.step_s)
        outcome = f"success at step {self.success_at}" if self.success_at is not None else "no success"
        pace = f"paced at {self.hz:g} Hz, late {self.late}" if self.period > 0 else "not paced"
        print(
            f"episode {self.episodes} (seed {self.seed}): {self.t} steps in "
            f"{time.monotonic() - self.started:.3f} s, {outcome}; round trip p50 {ms(percentile(rtt, 0.5))} ms "
            f"p99 {ms(percentile(rtt, 0.99))} ms max {ms(rtt[-1] if rtt else float('nan'))} ms; "
            f"env.step p50 {ms(percentile(steps, 0.5))} ms; {pace}" + (f"; {note}" if note else ""),
            flush=True,
        )
        if self.episodes == 1 and self.a.success_reward is None and not self.saw_is_success:
            print(
                f"warning: {self.a.env} did not set info['is_success'] in this episode, so no episode "
                "can succeed; give --success-reward R to complete the stage on a reward of at least R",
                flush=True,
            )

    def handle(self, op, req):
        with self.lock:
            if op == "tasks":
                return {"tasks": [self.task]}
            if op == "spec":
                self.check_task(req)
                return {"spec": self.spec}
            if op == "reset":
                return self.reset(req)
            if op == "step":
                return self.step(req)
            raise BridgeError(f"unknown operation `{op}` (tasks, spec, reset, step)")

    def summary(self):
        rtt = sorted(self.all_rtt)
        if rtt:
            print(
                f"{self.episodes} episodes, {len(rtt)} steps: round trip p50 {percentile(rtt, 0.5) * 1e3:.2f} ms "
                f"p99 {percentile(rtt, 0.99) * 1e3:.2f} ms",
                flush=True,
            )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", required=True, help="a gymnasium id, e.g. Pendulum-v1 (or module:Id)")
    ap.add_argument("--env-kwargs", help="keyword arguments for gymnasium.make, a JSON object")
    ap.add_argument("--import", dest="imports", action="append", default=[],
                    help="a module or .py file to import first (one that registers your environment)")
    ap.add_argument("--name", help="the bridge name (remote:NAME); default: the id in lower case")
    ap.add_argument("--task", help="the task name; default: the environment id")
    ap.add_argument("--instruction", help="the task's language instruction")
    ap.add_argument("--max-steps", type=int, help="episode length; default: max_episode_steps")
    ap.add_argument("--success-reward", type=float,
                    help="complete the stage on a step reward >= this (default: info['is_success'])")
    ap.add_argument("--continue-after-success", action="store_true",
                    help="keep the episode going after the stage is completed")
    ap.add_argument("--hz", type=float, help="control rate; default metadata['render_fps'], else 1/dt")
    ap.add_argument("--no-pace", action="store_true", help="step as soon as asked")
    ap.add_argument("--step-deadline-s", type=float, default=1.0,
                    help="longest env.step/env.reset may take (default 1 s)")
    ap.add_argument("--router", default="tcp/127.0.0.1:7447", help="Zenoh router endpoint")
    ap.add_argument("--zenoh-config", help="a zenoh JSON5 config file (TLS etc.); --router is then ignored")
    ap.add_argument("--namespace", default="foresight")
    a = ap.parse_args()
    if a.step_deadline_s <= 0:
        raise SystemExit("--step-deadline-s must be positive")

    for m in a.imports:
        import_module(m)
    try:
        import gymnasium as gym
        import numpy as np
    except ImportError as e:
        raise SystemExit(f"{e}: pip install gymnasium (it brings numpy)")
    import zenoh

    bridge = GymBridge(a, gym, np)
    name = a.name or "".join(c if c.isalnum() or c in "-_" else "-" for c in a.env.lower())
    if a.zenoh_config:
        conf = zenoh.Config.from_file(a.zenoh_config)
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([a.router]))
    session = zenoh.open(conf)

    def on_query(query):
        op = str(query.key_expr).rsplit("/", 1)[-1]
        try:
            req = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            if not isinstance(req, dict) or req.get("schema_version") != SCHEMA_VERSION:
                raise BridgeError(f"bridge schema {req.get('schema_version') if isinstance(req, dict) else None} is not {SCHEMA_VERSION}")
            body = bridge.handle(op, req)
        except BridgeError as e:
            body = {"error": str(e)}
        except Exception as e:  # the environment's own errors go back to the caller too
            body = {"error": f"{a.env}: {type(e).__name__}: {e}"}
        body["schema_version"] = SCHEMA_VERSION
        query.reply(query.key_expr, json.dumps(body).encode())

    key = f"{a.namespace}/env/{name}/*"
    queryable = session.declare_queryable(key, on_query)
    pace = f"paced at {bridge.hz:g} Hz" if bridge.period > 0 else f"{bridge.hz:g} Hz, not paced"
    print(
        f"gymnasium `{a.env}` serving {key}: task `{bridge.task}`, obs {bridge.obs_dim}, action "
        f"{bridge.action_dim}, {bridge.max_steps} steps, {pace}, step deadline {a.step_deadline_s:g} s, "
        f"success: {bridge.success_rule()}",
        flush=True,
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stop.wait()
    except KeyboardInterrupt:
        pass
    with bridge.lock:
        bridge.finish_episode(note="cut short by the shutdown")
        bridge.summary()
    queryable.undeclare()
    session.close()


if __name__ == "__main__":
    main()
