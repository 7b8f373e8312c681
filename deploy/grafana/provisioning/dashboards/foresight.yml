# Loads every dashboard JSON in /var/lib/grafana/dashboards (deploy/grafana/dashboards).
apiVersion: 1
providers:
  - name: foresight
    folder: foresight
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /var/lib/grafana/dashboards
      foldersFromFilesStructure: false
