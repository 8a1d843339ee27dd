# Pre-seeds the weights PVC once, before the Deployment starts: one download (or one copy) for
# the whole cluster instead of one per pod, which Google Drive's quota would refuse.
#   kubectl apply -f docker/k8s/service.yaml           # also creates the PVC
#   kubectl apply -f docker/k8s/weights-job.yaml
#   kubectl wait --for=condition=complete --timeout=30m job/reward-service-weights
#   kubectl apply -f docker/k8s/deployment.yaml -f docker/k8s/hpa.yaml
# The container md5-verifies the file and renames it into place atomically, so pods never read
# half a file, and a rerun on a seeded volume downloads nothing. Other sources:
#   a mirror:      args: ["weights", "fetch", "--no-progress", "--url", "https://mirror/attn.pth"]
#   a baked image (docker/Dockerfile.baked), no network at all:
#                  image: reward-service:cpu-baked
#                  args: ["weights", "import", "/opt/reward-service/weights/attn.pth",
#                         "--dest", "/weights/attn.pth", "--no-progress"]
apiVersion: batch/v1
kind: Job
metadata:
  name: reward-service-weights
  labels: {app: reward-service}
spec:
  backoffLimit: 4
  template:
    metadata:
      labels: {app: reward-service-weights}
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: weights
          image: reward-service:cpu
          args: ["weights", "fetch", "--no-progress"]
          env:
            - {name: REWARD_SERVICE_CHECKPOINT, value: /weights/attn.pth}
          resources:
            requests: {cpu: 500m, memory: 512Mi}
            limits: {memory: 1Gi}
          volumeMounts:
            - {name: weights, mountPath: /weights}
      volumes:
        - name: weights
          persistentVolumeClaim: {claimName: reward-service-weights}
