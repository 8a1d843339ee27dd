# KubeRay RayService: the reward service as a Ray Serve application on a Ray cluster in
# Kubernetes (install the KubeRay operator first). serveConfigV2 is serve_config.yaml's
# application (a test keeps them equal). The weights come from the PVC that
# docker/k8s/weights-job.yaml seeds, mounted read-only on every worker, as in docker/k8s/.
# Image: docker/ray/Dockerfile (the CUDA image plus Ray Serve).
apiVersion: ray.io/v1
kind: RayService
metadata:
  name: reward-service
spec:
  serveConfigV2: |
    applications:
      - name: reward-service
        route_prefix: /
        import_path: reward_service.ray:build
        runtime_env:
          env_vars:
            REWARD_SERVICE_CACHE_DIR: /cache
            REWARD_SERVICE_SHUTDOWN_GRACE_S: "30"
        args:
          num_cpus: 2
          num_gpus: 1
          max_ongoing_requests: 64
          autoscaling:
            min_replicas: 1
            max_replicas: 4
            target_ongoing_requests: 16
          settings:
            checkpoint: /weights/attn.pth
            device: cuda
            dtype: bfloat16
            batching:
              max_batch_frames: 32
              max_wait_ms: 20
  rayClusterConfig:
    enableInTreeAutoscaling: true
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"   # no replica on the head: it runs the controller and a proxy
        dashboard-host: 0.0.0.0
      template:
        spec:
          securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
          containers:
            - name: ray-head
              image: reward-service:ray
              ports:
                - {name: gcs, containerPort: 6379}
                - {name: dashboard, containerPort: 8265}
                - {name: serve, containerPort: 8000}
              resources:
                requests: {cpu: "1", memory: 2Gi}
                limits: {memory: 4Gi}
    workerGroupSpecs:
      - groupName: gpu
        replicas: 1
        minReplicas: 1
        maxReplicas: 4
        rayStartParams: {}
        template:
          spec:
            securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
            containers:
              - name: ray-worker
                image: reward-service:ray
                resources:
                  requests: {cpu: "3", memory: 6Gi}
                  limits: {memory: 10Gi, nvidia.com/gpu: 1}
                volumeMounts:
                  - {name: weights, mountPath: /weights, readOnly: true}
                  - {name: cache, mountPath: /cache}
            volumes:
              - name: weights
                persistentVolumeClaim: {claimName: reward-service-weights}
              - name: cache
                emptyDir: {}
