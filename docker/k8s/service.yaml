# One ClusterIP Service for both transports. gRPC runs over long-lived HTTP/2
# connections, which a ClusterIP balances per connection, not per request: put an
# HTTP/2-aware proxy in front (the nginx config in docker/nginx, an ingress with
# backend-protocol GRPC, or a service mesh) or use client-side balancing with the
# headless Service below.
apiVersion: v1
kind: Service
metadata:
  name: graspd
  labels:
    app.kubernetes.io/name: graspd
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: graspd
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
---
apiVersion: v1
kind: Service
metadata:
  name: graspd-headless
  labels:
    app.kubernetes.io/name: graspd
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: graspd
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
