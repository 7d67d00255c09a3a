# graspd on Kubernetes: the server image (docker/Dockerfile, target server).
# Probes use the service's own endpoints: liveness /healthz (the process answers),
# readiness /readyz (warmed up and not draining), startup /readyz while warming up.
# On termination graspd turns readiness off at once and keeps serving for
# GRASPD_DRAIN_DELAY_S (endpoints controllers and balancers notice), then finishes
# in-flight plans within GRASPD_SHUTDOWN_GRACE_S; terminationGracePeriodSeconds covers both.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: graspd
  labels:
    app.kubernetes.io/name: graspd
    app.kubernetes.io/component: server
spec:
  replicas: 2
  revisionHistoryLimit: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: graspd
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: graspd
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: graspd
          image: graspd:server
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          env:
            - name: GRASPD_MAX_IN_FLIGHT
              value: "2"
            - name: GRASPD_DRAIN_DELAY_S
              value: "5"
            - name: GRASPD_SHUTDOWN_GRACE_S
              value: "35"
            - name: GRASPD_REQUEST_TIMEOUT_S
              value: "30"
            - name: GRASPD_LOG_FORMAT
              value: json
            # API keys from a Secret (comma separated); no Secret = no keys = open.
            #   kubectl create secret generic graspd-api-keys --from-literal=api-keys=KEY1,KEY2
            - name: GRASPD_API_KEYS
              valueFrom:
                secretKeyRef:
                  name: graspd-api-keys
                  key: api-keys
                  optional: true
          volumeMounts:
            - name: tmp
              mountPath: /tmp
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          startupProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 1
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: tmp
          emptyDir: {}
