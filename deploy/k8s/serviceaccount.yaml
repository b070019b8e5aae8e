# The pods' own identity, with no token mounted and no role bound: the service never calls the Kubernetes API.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: wrench
  labels:
    app.kubernetes.io/name: wrench
automountServiceAccountToken: false
