# Ray Serve config of the reward service: `serve deploy docker/ray/serve_config.yaml` on a running
# cluster (`ray start --head`), or `serve run docker/ray/serve_config.yaml` for one machine.
# The same application is embedded in rayservice.yaml for KubeRay (a test keeps the two equal).
#
# One replica = one `reward-service serve` app (same routes, errors, /metrics) with its own engine
# and micro-batcher; Serve's proxy routes to replicas that are loaded and warm. Settings are the
# service's own (`settings:` here, or REWARD_SERVICE_* in `runtime_env.env_vars`); the other
# args are Serve's (see reward_service/ray/builder.py: ServeArgs).
# Serve's proxy has no header deadline or connection cap (its keep_alive_timeout_s and
# request_timeout_s start once a request's headers are in): expose nginx in front of it, with
# docker/nginx/reward-service.conf.template and `server <node>:8000;` as the upstream
# (docs/deployment.md, "Hostile clients"; tests/ray/test_serve_proxy.py runs it).
proxy_location: EveryNode
http_options:
  host: 0.0.0.0
  port: 8000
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
      num_gpus: 1            # fractions (0.5) put two replicas on one GPU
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
