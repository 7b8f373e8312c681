#!/usr/bin/env python3
"""Writes deploy/grafana/dashboards/foresight.json (the provisioned dashboard).

Edit the PANELS table here, then run `python3 deploy/grafana/make-dashboard.py`; the JSON is
committed so that Grafana needs nothing but the file. `.ci/deploy-smoke` runs every `expr` in
the JSON against a live Prometheus and fails when one returns no data.

Metric names: docs/protocol.md (Metrics) and the services' sources. `$__rate_interval` is
Grafana's; the smoke test substitutes a fixed window for it.
"""
import json
import os

W = "$__rate_interval"

# (title, unit, [(expr, legend)], kind) — kind: timeseries | stat
PANELS = [
    ("Success rate per task (actor episodes)", "percentunit", [
        (f'(sum by (task) (rate(foresight_actor_episodes_total{{outcome="success"}}[{W}]))'
         f' or 0 * sum by (task) (rate(foresight_actor_episodes_total[{W}])))'
         f' / sum by (task) (rate(foresight_actor_episodes_total[{W}]))', "{{task}}"),
    ], "timeseries"),
    ("Stage completion (fraction of episodes completing each stage)", "percentunit", [
        # A task whose episodes completed no stage yet has no stage series: show it as 0.
        (f'(sum by (task, stage) (rate(foresight_actor_stage_completions_total[{W}]))'
         f' / on (task) group_left sum by (task) (rate(foresight_actor_episodes_total[{W}])))'
         f' or 0 * sum by (task) (rate(foresight_actor_episodes_total[{W}]))',
         "{{task}} stage {{stage}}"),
    ], "timeseries"),
    ("Episodes/s", "ops", [
        (f'sum by (task, outcome) (rate(foresight_actor_episodes_total[{W}]))',
         "finished {{task}} {{outcome}}"),
        (f'sum(rate(foresight_labeler_episodes_total[{W}]))', "labeled (all)"),
        (f'sum(rate(foresight_learner_episodes_total[{W}]))', "stored in replay (all)"),
    ], "timeseries"),
    ("Learner losses", "none", [
        ('foresight_learner_loss', "{{component}}"),
    ], "timeseries"),
    ("AWR weight: mean and clip fraction", "none", [
        ('foresight_learner_awr_weight_mean', "mean w"),
        ('foresight_learner_awr_clip_fraction', "clip fraction (w = M)"),
    ], "timeseries"),
    ("Mean predicted potential (one-step V̂): failures vs successes", "none", [
        ('foresight_learner_potential', "{{label}}"),
    ], "timeseries"),
    ("Weights version per actor", "none", [
        ('max(foresight_learner_weights_version)', "learner (latest published)"),
        ('foresight_actor_weights_version', "actor {{instance}}"),
    ], "timeseries"),
    ("Weights staleness", "none", [
        ('scalar(max(foresight_learner_weights_version)) - foresight_actor_weights_version',
         "learner - actor {{instance}}"),
        ('foresight_actor_weights_staleness', "newest accepted - in use, {{instance}}"),
    ], "timeseries"),
    ("Decision latency p50 / p99 by K", "s", [
        (f'histogram_quantile(0.5, sum by (k, le) (rate(foresight_actor_decision_latency_seconds_bucket[{W}])))',
         "p50 K={{k}}"),
        (f'histogram_quantile(0.99, sum by (k, le) (rate(foresight_actor_decision_latency_seconds_bucket[{W}])))',
         "p99 K={{k}}"),
    ], "timeseries"),
    ("Spool depth (episodes waiting for an ack)", "none", [
        ('foresight_spool_depth', "actor {{instance}}"),
    ], "timeseries"),
    ("Ingest lag p50 / p99 (actor finished -> stored in replay)", "s", [
        (f'histogram_quantile(0.5, sum by (le) (rate(foresight_learner_ingest_lag_seconds_bucket[{W}])))',
         "p50"),
        (f'histogram_quantile(0.99, sum by (le) (rate(foresight_learner_ingest_lag_seconds_bucket[{W}])))',
         "p99"),
    ], "timeseries"),
    ("Replay store and online set", "none", [
        ('foresight_replay_episodes', "replay episodes"),
        ('foresight_learner_online_episodes', "online training set"),
    ], "timeseries"),
    ("Train steps/s and step", "none", [
        ('foresight_learner_train_steps_per_second', "steps/s"),
        ('foresight_learner_train_step', "step"),
    ], "timeseries"),
    ("Learning rate", "none", [
        ('foresight_learner_learning_rate', "learning rate"),
    ], "timeseries"),
    ("Refused messages/s by service and reason", "ops", [
        (f'sum by (service, reason) (rate(foresight_refused_messages_total[{W}])) or on () vector(0)',
         "{{service}} {{reason}}"),
    ], "timeseries"),
    ("Services up", "none", [
        ('sum by (service) (foresight_up)', "{{service}}"),
    ], "stat"),
]


def panel(i, title, unit, targets, kind):
    w, h = 12, 8
    return {
        "id": i + 1,
        "type": kind,
        "title": title,
        "datasource": {"type": "prometheus", "uid": "prometheus"},
        "gridPos": {"x": (i % 2) * w, "y": (i // 2) * h, "w": w, "h": h},
        "fieldConfig": {"defaults": {"unit": unit}, "overrides": []},
        "options": {"legend": {"displayMode": "list", "placement": "bottom"}},
        "targets": [
            {
                "refId": chr(ord("A") + j),
                "datasource": {"type": "prometheus", "uid": "prometheus"},
                "expr": expr,
                "legendFormat": legend,
            }
            for j, (expr, legend) in enumerate(targets)
        ],
    }


dashboard = {
    "uid": "foresight",
    "title": "foresight",
    "tags": ["foresight"],
    "timezone": "browser",
    "schemaVersion": 39,
    "version": 1,
    "refresh": "10s",
    "time": {"from": "now-1h", "to": "now"},
    "editable": True,
    "panels": [panel(i, *p) for i, p in enumerate(PANELS)],
    "templating": {"list": []},
    "annotations": {"list": []},
}

out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "dashboards", "foresight.json")
with open(out, "w") as f:
    json.dump(dashboard, f, indent=2)
    f.write("\n")
print(f"wrote {out}: {len(PANELS)} panels")
