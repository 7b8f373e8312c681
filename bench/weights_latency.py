"""Weight propagation and throughput of a `foresight up` run, from its logs and metrics snapshot.

For every weights version: the time from the learner's "published weights version N" log line to
each actor's "weights version N ... in use" line (same machine, same clock), then the time until
the version is in use on ALL actors. Also episodes/s end to end: the episodes the learner stored
and acked to this run's actors (their `foresight_spool_acked_total`, so a run resumed from an
earlier run's replay store counts only its own) over the online phase.

    python3 bench/weights_latency.py runs/up-<time>
"""
import datetime
import glob
import os
import re
import statistics
import sys

ANSI = re.compile(r"\x1b\[[0-9;]*m")
TS = re.compile(r"^(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+)Z")


def stamp(line):
    m = TS.match(ANSI.sub("", line))
    return datetime.datetime.fromisoformat(m.group(1)).timestamp() if m else None


def events(path, pattern):
    out = {}
    for line in open(path, errors="replace"):
        clean = ANSI.sub("", line)
        m = re.search(pattern, clean)
        t = stamp(line)
        if m and t is not None:
            out.setdefault(int(m.group(1)), t)
    return out


def main(run):
    logs = os.path.join(run, "logs")
    published = events(os.path.join(logs, "learner.log"), r"published weights version (\d+)")
    actors = sorted(glob.glob(os.path.join(logs, "actor-*.log")))
    received = [events(a, r"weights version (\d+) \(train step \d+\) in use") for a in actors]
    per_actor, all_actors, missed = [], [], 0
    for v, t0 in published.items():
        times = [r[v] - t0 for r in received if v in r]
        per_actor += times
        if len(times) == len(received):
            all_actors.append(max(times))
        else:
            missed += 1
    q = lambda xs, p: sorted(xs)[min(len(xs) - 1, int(p * len(xs)))] * 1e3
    print(f"{len(actors)} actors, {len(published)} versions published")
    print(f"publish -> in use on one actor: p50 {q(per_actor, 0.5):.1f} ms, p99 {q(per_actor, 0.99):.1f} ms")
    print(f"publish -> in use on all {len(actors)} actors: p50 {q(all_actors, 0.5):.1f} ms, "
          f"p99 {q(all_actors, 0.99):.1f} ms, max {max(all_actors) * 1e3:.1f} ms "
          f"({len(all_actors)} versions; {missed} superseded before reaching every actor)")
    acked = 0.0
    for prom in glob.glob(os.path.join(run, "metrics", "actor-*.prom")):
        for line in open(prom):
            if line.startswith("foresight_spool_acked_total "):
                acked += float(line.split()[1])
    if published:
        span = max(published.values()) - min(published.values())
        print(f"episodes stored and acked: {acked:.0f} over {span:.0f} s online = {acked / span:.2f} episodes/s")

if __name__ == "__main__":
    main(sys.argv[1])
