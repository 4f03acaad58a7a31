# Rules for prometheus-adapter (the custom metrics API behind hpa.yaml): exposes the server's
# citymesh_tasks_outstanding, scraped from the citymesh-server Service, as an object metric of
# that Service. Mount as the adapter's config (--config=/etc/adapter/config.yaml).
apiVersion: v1
kind: ConfigMap
metadata:
  name: citymesh-prometheus-adapter
  labels:
    app.kubernetes.io/name: citymesh
    app.kubernetes.io/component: autoscaling
data:
  config.yaml: |
    rules:
      - seriesQuery: 'citymesh_tasks_outstanding{namespace!="",service!=""}'
        resources:
          overrides:
            namespace: {resource: namespace}
            service: {resource: service}
        name:
          matches: citymesh_tasks_outstanding
        metricsQuery: 'max(<<.Series>>{<<.LabelMatchers>>}) by (<<.GroupBy>>)'
