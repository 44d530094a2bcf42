# Grafana dashboard provisioning: loads dashboards/*.json into a "Sentinel" folder.
apiVersion: 1
providers:
  - name: sentinel
    folder: Sentinel
    type: file
    disableDeletion: false
    updateIntervalSeconds: 30
    allowUiUpdates: true
    options:
      # Point this at the repository's dashboards/ directory (absolute path).
      path: /etc/sentinel/dashboards
      foldersFromFilesStructure: false
