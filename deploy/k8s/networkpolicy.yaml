# Ingress to the service ports only: the API and streams (http 8000, lean WebSocket stream 8001, gRPC 50051) from the namespaces of the robot
# controllers (label them wrench.io/client=true; controllers outside the cluster need an ipBlock rule for their
# network here), and /metrics (on http) from Prometheus in the namespace `monitoring`. No egress at all: the
# service opens no connection of its own (the registry is a mounted volume), so a compromised pod reaches nothing.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: wrench
  labels:
    app.kubernetes.io/name: wrench
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: wrench
  policyTypes:
    - Ingress
    - Egress
  ingress:
    - from:
        - namespaceSelector:
            matchLabels:
              wrench.io/client: "true"
      ports:
        - port: http
          protocol: TCP
        - port: stream
          protocol: TCP
        - port: grpc
          protocol: TCP
    - from:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: monitoring
      ports:
        - port: http
          protocol: TCP
  egress: []
