# ClientIP affinity: a controller that reconnects its WebSocket/gRPC stream lands on the same pod (its session
# state, tare reference and pinned model version live in that pod).
apiVersion: v1
kind: Service
metadata:
  name: wrench
  labels:
    app.kubernetes.io/name: wrench
spec:
  selector:
    app.kubernetes.io/name: wrench
  sessionAffinity: ClientIP
  sessionAffinityConfig:
    clientIP:
      timeoutSeconds: 3600
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
    - name: stream
      port: 8001
      targetPort: stream
      protocol: TCP
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
