"""A remote environment for foresight actors, served over Zenoh (docs/env-bridge.md).

This is how an outside simulator or a robot driver connects: answer `tasks`, `spec`, `reset` and
`step` queries on <namespace>/env/<name>/* with JSON. The environment here is a small 3-D reach:
move a point to a target; one stage ("reach the target"), completed within 5 cm.

    pip install eclipse-zenoh
    python examples/python/remote_env.py --router tcp/127.0.0.1:7447 --name reach
    foresight actor --router tcp/127.0.0.1:7447 --set env=\"remote:reach\"
"""
import argparse
import json
import random
import threading

import zenoh

SCHEMA_VERSION = 1
TASK = "reach"
MAX_STEPS = 50
SPEC = {
    "task": TASK,
    "instruction": "move the gripper to the target",
    "obs_dim": 6,
    "action_dim": 3,
    "privileged_dim": 3,
    "control_hz": 20.0,
    "max_steps": MAX_STEPS,
    "stage_names": ["reach the target"],
}


class Reach:
    def __init__(self):
        self.pos = [0.0, 0.0, 0.0]
        self.target = [0.0, 0.0, 0.0]
        self.t = 0
        self.done = False

    def observation(self):
        return {"state": self.pos + self.target, "privileged": [self.distance(), float(self.t), 0.0]}

    def distance(self):
        return sum((p - q) ** 2 for p, q in zip(self.pos, self.target)) ** 0.5

    def reset(self, seed):
        rng = random.Random(seed)
        self.pos = [rng.uniform(-0.3, 0.3) for _ in range(3)]
        self.target = [rng.uniform(-0.3, 0.3) for _ in range(3)]
        self.t = 0
        self.done = False
        return self.observation()

    def step(self, action):
        if len(action) != SPEC["action_dim"]:
            raise ValueError(f"action has {len(action)} values, this environment takes {SPEC['action_dim']}")
        events = []
        if self.t == 0:
            events.append({"step": 0, "stage": 0, "kind": "entered"})
        # Velocity control: 1.0 = 0.4 m/s at 20 Hz.
        self.pos = [p + max(-1.0, min(1.0, a)) * 0.02 for p, a in zip(self.pos, action)]
        if self.distance() < 0.05 and not self.done:
            events.append({"step": self.t, "stage": 0, "kind": "completed"})
            self.done = True
        self.t += 1
        return {"observation": self.observation(), "events": events, "done": self.done or self.t >= MAX_STEPS}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--router", default="tcp/127.0.0.1:7447")
    ap.add_argument("--namespace", default="foresight")
    ap.add_argument("--name", default="reach")
    a = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([a.router]))
    session = zenoh.open(conf)
    env = Reach()
    lock = threading.Lock()

    def on_query(query):
        op = str(query.key_expr).rsplit("/", 1)[-1]
        try:
            req = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            if req.get("schema_version") != SCHEMA_VERSION:
                raise ValueError(f"bridge schema {req.get('schema_version')} is not {SCHEMA_VERSION}")
            with lock:
                if op == "tasks":
                    body = {"tasks": [TASK]}
                elif op == "spec":
                    body = {"spec": SPEC}
                elif op == "reset":
                    body = {"observation": env.reset(int(req["seed"]))}
                elif op == "step":
                    body = env.step([float(x) for x in req["action"]])
                else:
                    raise ValueError(f"unknown operation `{op}`")
        except Exception as e:  # every problem goes back to the actor as an error reply
            body = {"error": str(e)}
        body["schema_version"] = SCHEMA_VERSION
        query.reply(query.key_expr, json.dumps(body).encode())

    key = f"{a.namespace}/env/{a.name}/*"
    queryable = session.declare_queryable(key, on_query)
    print(f"remote env `{a.name}` serving {key}", flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    queryable.undeclare()
    session.close()


if __name__ == "__main__":
    main()
