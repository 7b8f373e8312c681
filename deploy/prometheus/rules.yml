# Alerts for a foresight cluster. Metric names: docs/protocol.md (Metrics) and the services'
# sources; `service` is set by the scrape config (DNS name or file_sd label).
groups:
  - name: foresight
    rules:
      - alert: ForesightServiceDown
        expr: up{job="foresight"} == 0
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.service }} at {{ $labels.instance }} is not serving metrics"

      - alert: ForesightLearnerStalled
        # The learner is up but its step has not moved in 5 minutes.
        expr: |
          max by (instance) (foresight_up{service="learner"}) == 1
          and on (instance)
          max by (instance) (changes(foresight_learner_train_step[5m])) == 0
        for: 5m
        labels: {severity: critical}
        annotations:
          summary: "learner {{ $labels.instance }} has not trained a step in 5 minutes"

      - alert: ForesightActorStale
        # Version lag: the learner's latest published version minus the one the actor runs.
        expr: |
          scalar(max(foresight_learner_weights_version)) - foresight_actor_weights_version > 3
        for: 2m
        labels: {severity: warning}
        annotations:
          summary: "actor {{ $labels.instance }} is {{ $value }} weight versions behind the learner"

      - alert: ForesightNoEpisodes
        # Actors are up but the learner stored no episode in 10 minutes.
        expr: |
          sum(foresight_up{service="actor"}) > 0
          and on ()
          sum(increase(foresight_learner_episodes_total[10m])) == 0
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "no episodes reached the replay store in 10 minutes"

      - alert: ForesightRefusedMessagesRising
        expr: sum by (service, key, reason) (rate(foresight_refused_messages_total[5m])) > 0.1
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.service }} refuses messages on {{ $labels.key }} ({{ $labels.reason }}): {{ $value | humanize }}/s"

      - alert: ForesightSpoolGrowing
        # An actor keeps finished episodes it cannot get acked.
        expr: foresight_spool_depth > 50 and delta(foresight_spool_depth[10m]) > 0
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "actor {{ $labels.instance }} holds {{ $value }} unacked episodes and rising"

      - alert: ForesightSpoolFull
        # An actor's spool reached spool_max_bytes: it pauses rollouts until acks drain it.
        expr: foresight_spool_full == 1
        for: 2m
        labels: {severity: warning}
        annotations:
          summary: "actor {{ $labels.instance }} paused rollouts: its spool is at its byte quota"

      - alert: ForesightReplayFull
        # The learner's replay log reached replay_max_bytes: new episodes are refused, not
        # acked, and wait in the actors' spools (docs/security.md, "Byte bounds").
        expr: foresight_replay_full == 1
        for: 2m
        labels: {severity: warning}
        annotations:
          summary: "learner {{ $labels.instance }} refuses new episodes: its replay log is at replay_max_bytes"

      - alert: ForesightDiskWriteErrors
        # A full disk (or a file size limit): the spool, the replay store or checkpoints can't
        # be written; services keep running and nothing unstored is acked.
        expr: foresight_spool_write_failing == 1 or increase(foresight_learner_store_errors_total[5m]) > 0 or increase(foresight_learner_disk_errors_total[5m]) > 0
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.instance }} cannot write to its disk (free space there)"

      - alert: ForesightForgedMessages
        # Messages with no, a foreign or a broken signature (docs/security.md): someone who is
        # not the learner or the labeler publishes on their keys, or keys are out of step.
        expr: |
          sum by (service, key, reason) (increase(foresight_refused_messages_total{reason=~"unsigned|unknown_signer|bad_signature|actor_mismatch"}[5m])) > 0
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.service }} refused {{ $value }} {{ $labels.reason }} messages on {{ $labels.key }}"

      - alert: ForesightEpisodesQuarantined
        expr: sum by (service, reason) (increase(foresight_quarantined_total[10m])) > 0
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.service }} quarantined {{ $value }} episodes ({{ $labels.reason }})"

      - alert: ForesightLearnerSkippingBatches
        expr: sum(increase(foresight_learner_skipped_batches_total[10m])) > 0
        labels: {severity: warning}
        annotations:
          summary: "the learner skipped {{ $value }} non-finite batches in 10 minutes"
