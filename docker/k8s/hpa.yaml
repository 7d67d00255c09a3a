# Scale on CPU: a plan is CPU-bound, and each replica runs at most
# GRASPD_MAX_IN_FLIGHT of them (refusing more with 429 / RESOURCE_EXHAUSTED).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: graspd
  labels:
    app.kubernetes.io/name: graspd
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: graspd
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 30
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
