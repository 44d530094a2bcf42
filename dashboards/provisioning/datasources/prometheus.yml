# Grafana datasource provisioning: the Prometheus that scrapes the fleet.
apiVersion: 1
datasources:
  - name: Sentinel Prometheus
    uid: sentinel-prometheus
    type: prometheus
    access: proxy
    url: http://127.0.0.1:9090
    isDefault: true
    jsonData:
      timeInterval: 5s
