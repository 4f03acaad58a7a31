# citymesh-server: one replica per data directory (it holds DATA/lock), so a StatefulSet with
# one persistent volume; the Service is both the StatefulSet's governing service and the address
# clients and workers use (http://citymesh-server:8080).
apiVersion: v1
kind: Service
metadata:
  name: citymesh-server
  labels:
    app.kubernetes.io/name: citymesh
    app.kubernetes.io/component: server
  annotations:
    # Scraped by Prometheus; prometheus-adapter turns citymesh_tasks_outstanding into the
    # worker autoscaler's metric (hpa.yaml, prometheus-adapter.yaml).
    prometheus.io/scrape: "true"
    prometheus.io/port: "8080"
    prometheus.io/path: /metrics
spec:
  selector:
    app.kubernetes.io/name: citymesh
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8080
      targetPort: http
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: citymesh-server
  labels:
    app.kubernetes.io/name: citymesh
    app.kubernetes.io/component: server
spec:
  serviceName: citymesh-server
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: citymesh
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: citymesh
        app.kubernetes.io/component: server
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        runAsNonRoot: true
      # SIGTERM: the server stops its listener and closes SQLite cleanly.
      terminationGracePeriodSeconds: 30
      containers:
        - name: server
          image: citymesh:0.1.0
          command: ["citymesh-server"]
          args: ["serve", "--data", "/var/lib/citymesh", "--listen", "0.0.0.0:8080"]
          ports:
            - name: http
              containerPort: 8080
          readinessProbe:
            httpGet:
              path: /health
              port: http
            periodSeconds: 5
            failureThreshold: 3
          livenessProbe:
            httpGet:
              path: /health
              port: http
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              cpu: "4"
              memory: 4Gi
          volumeMounts:
            - name: data
              mountPath: /var/lib/citymesh
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 200Gi
