# A voluntary disruption (node drain, cluster upgrade) takes at most one pod at a time: with at least two
# replicas (hpa.yaml) one keeps serving while the streams of the evicted pod reconnect and resume on it.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: wrench
  labels:
    app.kubernetes.io/name: wrench
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: wrench
