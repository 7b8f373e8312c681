"""A client of `foresight serve` for a robot's own control loop (docs/serve.md).

The server answers JSON queries on <namespace>/policy/<name>/{info,act}: an observation and a
task in; the best of K action chunks, its potential and the policy version out. `PolicyClient`
below is all a control loop needs; `request()` returns at once, so the next chunk can be asked
for while the current one is still being executed (what `--demo` shows).

    pip install eclipse-zenoh
    foresight serve --checkpoint runs/x/checkpoints/latest --listen tcp/127.0.0.1:7460
    python examples/python/policy_client.py --connect tcp/127.0.0.1:7460 --demo
    python examples/python/policy_client.py --router tcp/127.0.0.1:7447 --demo   # via a router
"""
import argparse
import json
import math
import os
import random
import sys
import time

import zenoh

SCHEMA_VERSION = 1


class PolicyError(Exception):
    """The server refused the request (its message says what is wrong), or did not answer."""


class PendingChunk:
    """A request in flight: `result()` waits for the reply."""

    def __init__(self, replies, key, timeout, sent):
        self._replies = replies
        self._key = key
        self._timeout = timeout
        self.sent = sent

    def result(self):
        for reply in self._replies:
            if reply.ok is None:
                raise PolicyError(f"{self._key}: zenoh error {reply.err.payload.to_bytes()!r}")
            body = json.loads(reply.ok.payload.to_bytes())
            if "error" in body:
                raise PolicyError(f"{self._key}: {body['error']}")
            body["round_trip_ms"] = (time.monotonic() - self.sent) * 1e3
            return body
        raise PolicyError(
            f"no policy server answered on {self._key} within {self._timeout} s; "
            "is `foresight serve` running (same namespace and name)?"
        )


class PolicyClient:
    def __init__(self, session, name="default", namespace="foresight", timeout=5.0, check=True):
        self.session = session
        self.prefix = f"{namespace}/policy/{name}"
        self.timeout = timeout
        self.check = check
        self._info = None

    def _get(self, op, body):
        key = f"{self.prefix}/{op}"
        payload = body if isinstance(body, bytes) else json.dumps(body, allow_nan=True).encode()
        sent = time.monotonic()
        replies = self.session.get(key, payload=payload, timeout=self.timeout)
        return PendingChunk(replies, key, self.timeout, sent)

    def info(self):
        """Tasks, obs_dim, action_dim, horizon, k, max_k, policy_version. A server that has just
        started may not be routed to yet: asked again until the timeout."""
        deadline = time.monotonic() + self.timeout
        while True:
            try:
                self._info = self._get("info", {"schema_version": SCHEMA_VERSION}).result()
                return self._info
            except PolicyError:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.05)

    def request(self, task, observation, k=None, seed=None, request_id=None):
        """Sends an act request and returns at once; `.result()` on the returned object waits
        for the chunk: {"actions": [[..]] (horizon x action_dim), "potential": [..],
        "chunk_potential", "scores", "chosen", "k", "policy_version", "server_ms"}."""
        obs = [float(v) for v in observation]
        if self.check:
            info = self._info or self.info()
            if task not in info["tasks"]:
                raise PolicyError(f"task {task!r} is not one of {info['tasks']}")
            if len(obs) != info["obs_dim"]:
                raise PolicyError(f"observation has {len(obs)} values, the policy takes {info['obs_dim']}")
            if not all(math.isfinite(v) for v in obs):
                raise PolicyError("observation holds a non-finite value")
        body = {"schema_version": SCHEMA_VERSION, "task": task, "observation": obs}
        if k is not None:
            body["k"] = k
        if seed is not None:
            body["seed"] = seed
        if request_id is not None:
            body["request_id"] = request_id
        return self._get("act", body)

    def act(self, task, observation, **kw):
        """`request(...)` and wait for it."""
        return self.request(task, observation, **kw).result()

    def send_raw(self, op, payload):
        """Sends `payload` bytes as they are (for testing the server's checks)."""
        return self._get(op, payload).result()


def open_session(a):
    conf = zenoh.Config()
    if a.router:
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([a.router]))
    else:
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
        conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    if a.certs:
        # mutual TLS with a certificate of `foresight certs init` (docs/serve.md): through a
        # router with access control only the `policy-client` certificate may ask for chunks
        tls = lambda k, v: conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))  # noqa: E731
        tls("root_ca_certificate", os.path.join(a.certs, "ca.pem"))
        tls("connect_certificate", os.path.join(a.certs, f"{a.cert}.pem"))
        tls("connect_private_key", os.path.join(a.certs, f"{a.cert}.key"))
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
    return zenoh.open(conf)


def demo(client, a):
    """A control loop at `--hz` that executes `--execute-steps` of each chunk. With --sync it
    asks for the next chunk only when the current one is done (the robot waits a round trip
    every chunk); by default the next chunk is requested `--lead` steps before the current one
    ends, from the observation at that moment, and the loop only waits if it is not back yet."""
    info = client.info()
    task = a.task or info["tasks"][0]
    dt = 1.0 / a.hz
    rng = random.Random(0)
    state = [rng.uniform(-0.1, 0.1) for _ in range(info["obs_dim"])]

    def execute(action):  # the robot: here, a first-order system driven by the action
        for i in range(len(state)):
            state[i] += 0.05 * (action[i % len(action)] if action else 0.0) + rng.gauss(0, 0.001)
        time.sleep(dt)

    steps = min(a.execute_steps, info["horizon"])
    waited, round_trips, on_server = [], [], []
    chunk = client.act(task, state)
    for _ in range(a.chunks):
        pending = None
        for step in range(steps):
            if not a.sync and step == max(0, steps - a.lead) and pending is None:
                pending = client.request(task, state)  # in flight while the robot moves
            execute(chunk["actions"][step])
        t = time.monotonic()
        nxt = pending.result() if pending is not None else client.act(task, state)
        waited.append((time.monotonic() - t) * 1e3)
        round_trips.append(nxt["round_trip_ms"])
        on_server.append(nxt["server_ms"])
        chunk = nxt
    waited.sort()
    round_trips.sort()
    on_server.sort()
    # Asynchronously, the reply is read only when the chunk is needed: no round trip to show.
    rtt = f"round trip p50 {round_trips[len(round_trips) // 2]:.2f} ms, " if a.sync else ""
    print(
        f"{'sync' if a.sync else 'async'} control loop: {a.chunks} chunks of {steps} steps at "
        f"{a.hz} Hz, task {task}, K {chunk['k']}, policy step {chunk['policy_version']['step']}; "
        f"{rtt}on the server p50 {on_server[len(on_server) // 2]:.2f} ms; the robot waited for a chunk "
        f"p50 {waited[len(waited) // 2]:.2f} ms, max {waited[-1]:.2f} ms; "
        f"last chunk potential {chunk['chunk_potential']:.3f}",
        flush=True,
    )


def check(client):
    """What tests/serve.rs runs: chunks from a real checkpoint, and bad input answered with a
    clear error while the server keeps serving."""
    info = client.info()
    task, od, h, da = info["tasks"][0], info["obs_dim"], info["horizon"], info["action_dim"]
    r = client.act(task, [0.1] * od, k=3, seed=7)
    assert len(r["actions"]) == h and all(len(row) == da for row in r["actions"]), r
    assert len(r["potential"]) == h and len(r["scores"]) == 3 and 0 <= r["chosen"] < 3, r
    assert r["policy_version"]["step"] == info["policy_version"]["step"], r
    assert client.act(task, [0.1] * od, k=3, seed=7)["actions"] == r["actions"], "seeded replies differ"
    raw = PolicyClient(client.session, check=False)
    raw.prefix = client.prefix
    bad = [
        ("wrong length", lambda: raw.act(task, [0.0] * (od + 1)), f"the policy takes obs_dim = {od}"),
        ("NaN", lambda: raw.act(task, [float("nan")] * od), "finite"),
        ("unknown task", lambda: raw.act("fly_to_the_moon", [0.0] * od), "not one of this policy's tasks"),
        ("k too large", lambda: raw.act(task, [0.0] * od, k=100000), "max_k"),
        ("not JSON", lambda: raw.send_raw("act", b"\xff\x00garbage"), "not a valid act request"),
        ("too large", lambda: raw.send_raw("act", b" " * (info["max_request_bytes"] + 1)), "at most"),
    ]
    for what, call, needle in bad:
        try:
            call()
        except PolicyError as e:
            assert needle in str(e), f"{what}: {e}"
            print(f"refused ({what}): {e}", flush=True)
        else:
            raise AssertionError(f"{what}: the server accepted it")
    # Asynchronous use: two requests in flight at once, both answered.
    p1 = client.request(task, [0.2] * od, request_id="a")
    p2 = client.request(task, [0.3] * od, request_id="b")
    assert (p1.result()["request_id"], p2.result()["request_id"]) == ("a", "b")
    assert len(client.act(task, [0.0] * od)["actions"]) == h  # still serving
    print("policy client checks passed", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--router", help="a zenoh router to connect to as a client")
    ap.add_argument("--connect", default="tcp/127.0.0.1:7460", help="the server's endpoint (peer mode)")
    ap.add_argument("--namespace", default="foresight")
    ap.add_argument("--name", default="default")
    ap.add_argument("--certs", help="a `foresight certs init` directory: connect with mutual TLS (tls/ endpoints)")
    ap.add_argument("--cert", default="policy-client", help="the certificate in --certs (default policy-client)")
    ap.add_argument("--timeout", type=float, default=5.0)
    ap.add_argument("--task")
    ap.add_argument("--demo", action="store_true")
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--sync", action="store_true")
    ap.add_argument("--hz", type=float, default=20.0)
    ap.add_argument("--execute-steps", type=int, default=4)
    ap.add_argument("--lead", type=int, default=2)
    ap.add_argument("--chunks", type=int, default=20)
    a = ap.parse_args()
    session = open_session(a)
    client = PolicyClient(session, a.name, a.namespace, a.timeout)
    try:
        if a.check:
            check(client)
        if a.demo:
            demo(client, a)
        if not (a.check or a.demo):
            print(json.dumps(client.info(), indent=2))
    except PolicyError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
