# Workers follow the work: one worker (1 slot) per task queued or leased. The metric is the
# server's citymesh_tasks_outstanding gauge (= citymesh_queue_depth + citymesh_leases_active at
# /metrics), read through the custom metrics API (prometheus-adapter.yaml). Counting leased
# tasks too keeps busy workers from being scaled away when the queue drains.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: citymesh-worker
  labels:
    app.kubernetes.io/name: citymesh
    app.kubernetes.io/component: worker
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: citymesh-worker
  minReplicas: 1
  maxReplicas: 32
  metrics:
    - type: Object
      object:
        describedObject:
          apiVersion: v1
          kind: Service
          name: citymesh-server
        metric:
          name: citymesh_tasks_outstanding
        target:
          type: AverageValue
          averageValue: "1"
  behavior:
    scaleDown:
      # A dense fan-out ends task by task; wait before giving the nodes back.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 4
          periodSeconds: 60
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 8
          periodSeconds: 30
