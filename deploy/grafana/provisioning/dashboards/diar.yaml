# Loads deploy/grafana/diar-dashboard.json (mounted at /var/lib/grafana/dashboards by compose).
apiVersion: 1
providers:
  - name: diar
    folder: DIAR
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /var/lib/grafana/dashboards
      foldersFromFilesStructure: false
