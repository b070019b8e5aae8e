# One uvicorn worker per pod (the service is single-threaded by design: estimators run on its event loop);
# scale with replicas (see hpa.yaml). No CPU limit: CFS throttling would show up as latency spikes at 1 kHz.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: wrench
  labels:
    app.kubernetes.io/name: wrench
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: wrench
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: wrench
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      # The service never talks to the Kubernetes API: no service-account token in the pod.
      serviceAccountName: wrench
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 15
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: wrench
          # A versioned tag (the project version); pin the pushed image by digest, see deploy/README.md.
          image: wrench:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: stream
              containerPort: 8001
              protocol: TCP
          envFrom:
            - configMapRef:
                name: wrench-config
          env:
            - name: WRENCH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: wrench-registry-token
                  key: token
                  optional: true
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            initialDelaySeconds: 2
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 30
          resources:
            requests:
              cpu: "1"
              memory: 768Mi
            limits:
              memory: 1536Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: models
              mountPath: /models
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: models
          persistentVolumeClaim:
            claimName: wrench-models
            readOnly: true
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
