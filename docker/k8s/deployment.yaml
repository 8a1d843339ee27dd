# One reward-service replica per GPU (or per CPU node), stateless: scale with replicas / the HPA.
# Weights come from a PersistentVolumeClaim, mounted read-only, that weights-job.yaml fills once
# (apply it and wait for it first). Pods never download: many pods starting together would each
# hit Google Drive's quota. A pod that starts before the volume is seeded exits with a one-line
# error naming the missing file and is restarted (with back-off) until the Job has finished.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: reward-service
  labels: {app: reward-service}
spec:
  replicas: 2
  selector:
    matchLabels: {app: reward-service}
  template:
    metadata:
      labels: {app: reward-service}
    spec:
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: reward-service
          image: reward-service:cuda
          args: ["serve"]
          ports:
            - {name: http, containerPort: 8000}
          env:
            - {name: REWARD_SERVICE_CHECKPOINT, value: /weights/attn.pth}
            - {name: REWARD_SERVICE_CACHE_DIR, value: /cache}
            - {name: REWARD_SERVICE_HOST, value: 0.0.0.0}
            - {name: REWARD_SERVICE_PORT, value: "8000"}
            - {name: REWARD_SERVICE_DEVICE, value: cuda}
            - {name: REWARD_SERVICE_DTYPE, value: bfloat16}
            - {name: REWARD_SERVICE_SHUTDOWN_GRACE_S, value: "30"}
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 8Gi, nvidia.com/gpu: 1}
          startupProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
            failureThreshold: 3
          volumeMounts:
            - {name: weights, mountPath: /weights, readOnly: true}
            - {name: cache, mountPath: /cache}
      volumes:
        - name: weights
          persistentVolumeClaim: {claimName: reward-service-weights}
        - name: cache
          emptyDir: {}
