# Alerts named in the runbook (docs/operations.md#runbook).
groups:
  - name: diar-server
    rules:
      - alert: DiarOverloaded
        expr: |
          sum by (instance) (rate(diar_requests_total{code="RESOURCE_EXHAUSTED"}[5m])) > 0.1
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }} refuses calls: inference queue or episode table full"
          runbook: docs/operations.md#overload
      - alert: DiarStepLatencyHigh
        expr: |
          histogram_quantile(0.99,
            sum by (instance, le) (rate(diar_act_duration_seconds_bucket{replanned="false"}[5m]))
          ) > 0.1
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }}: p99 of steps that did not re-plan above 100 ms (a 10 Hz loop)"
          runbook: docs/operations.md#overload
      - alert: DiarReloadFailed
        expr: increase(diar_model_reloads_total{outcome="failed"}[15m]) > 0
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }} refused a bundle; the previous version keeps serving"
          runbook: docs/operations.md#bad-bundle
      - alert: DiarNoModelServing
        expr: sum by (instance) (diar_model_info) == 0
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.instance }} serves no model version"
          runbook: docs/operations.md#bad-bundle
      - alert: DiarDown
        expr: up{job="diar-server"} == 0
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.instance }} does not answer scrapes"
          runbook: docs/operations.md#drain
      - alert: DiarResumesFailing
        expr: |
          sum by (instance, outcome) (
            rate(diar_episode_resumes_total{outcome=~"forged|expired|unknown_version|no_key"}[5m])
          ) > 0
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }} refuses resumes ({{ $labels.outcome }}): episodes cannot fail over to it"
          runbook: docs/operations.md#failover
