# citymesh-worker: stateless, talks only HTTP to the server Service; the replica count is set
# by hpa.yaml. The worker token is a Secret the operator creates once (README, "Running on a
# cluster"):
#   kubectl create secret generic citymesh-worker-token --from-literal=token="$(kubectl exec \
#     citymesh-server-0 -- citymesh-server token create --data /var/lib/citymesh --tenant workers --worker)"
apiVersion: apps/v1
kind: Deployment
metadata:
  name: citymesh-worker
  labels:
    app.kubernetes.io/name: citymesh
    app.kubernetes.io/component: worker
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: citymesh
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: citymesh
        app.kubernetes.io/component: worker
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        runAsNonRoot: true
      # On scale-down the worker gets SIGTERM, stops leasing and lets its task finish for
      # --drain-seconds (then hands it back as retryable) — below this grace period.
      terminationGracePeriodSeconds: 120
      containers:
        - name: worker
          image: citymesh:0.1.0
          command: ["citymesh-worker"]
          # --memory-limit below the container limit: a stage that needs more fails with its
          # own message instead of the pod being OOM-killed.
          args: ["--slots", "1", "--memory-limit", "7000000000", "--scratch", "/scratch",
                 "--drain-seconds", "100"]
          env:
            - name: CITYMESH_SERVER
              value: http://citymesh-server:8080
            - name: CITYMESH_WORKER_TOKEN
              valueFrom:
                secretKeyRef:
                  name: citymesh-worker-token
                  key: token
          resources:
            requests:
              cpu: "2"
              memory: 6Gi
            limits:
              cpu: "2"
              memory: 8Gi
          volumeMounts:
            - name: scratch
              mountPath: /scratch
      volumes:
        - name: scratch
          emptyDir:
            sizeLimit: 50Gi
