# reward-service stack.
#   docker compose up                                   fetch the official weights, then serve :8000
#   REWARD_SERVICE_CHECKPOINT=synthetic:0 docker compose up   offline: untrained weights (says so)
#   docker compose --profile gpu up reward-service-gpu  CUDA image on an NVIDIA GPU (:8000)
#   docker compose --profile scale up                   N replicas behind nginx (:8080)
# The service is configured only through REWARD_SERVICE_* variables (see README,
# "Configuration"). Ports are published on the host's loopback only, by default:
#   REWARD_PUBLISH_ADDRESS (127.0.0.1; 0.0.0.0 exposes the API to the network: configure auth
#   first), REWARD_PUBLISH_PORT (8000), REWARD_NGINX_PORT (8080).

x-service-env: &service-env
  REWARD_SERVICE_CHECKPOINT: ${REWARD_SERVICE_CHECKPOINT:-/weights/attn.pth}
  REWARD_SERVICE_CACHE_DIR: /cache
  REWARD_SERVICE_HOST: 0.0.0.0
  REWARD_SERVICE_PORT: "8000"
  REWARD_SERVICE_LIMITS__MAX_BODY_BYTES: "67108864"
  REWARD_SERVICE_SHUTDOWN_GRACE_S: "30"

services:
  weights:
    # One-shot: download attn.pth into the weights volume unless it is already there (md5
    # checked); a no-op when REWARD_SERVICE_CHECKPOINT is synthetic:<seed>.
    image: reward-service:cpu
    build:
      context: .
      dockerfile: docker/Dockerfile
    command: ["weights", "fetch", "--no-progress"]
    environment: *service-env
    volumes:
      - weights:/weights
    restart: "no"

  reward-service:
    image: reward-service:cpu
    build:
      context: .
      dockerfile: docker/Dockerfile
    command: ["serve"]
    environment: *service-env
    ports:
      - "${REWARD_PUBLISH_ADDRESS:-127.0.0.1}:${REWARD_PUBLISH_PORT:-8000}:8000"
    volumes:
      - weights:/weights:ro
      - cache:/cache
    depends_on:
      weights:
        condition: service_completed_successfully
    stop_grace_period: 40s
    restart: unless-stopped

  reward-service-gpu:
    profiles: ["gpu"]
    image: reward-service:cuda
    build:
      context: .
      dockerfile: docker/Dockerfile.cuda
    command: ["serve"]
    environment:
      <<: *service-env
      REWARD_SERVICE_DEVICE: cuda
      REWARD_SERVICE_DTYPE: bfloat16
    ports:
      - "${REWARD_PUBLISH_ADDRESS:-127.0.0.1}:${REWARD_PUBLISH_PORT:-8000}:8000"
    volumes:
      - weights:/weights:ro
      - cache:/cache
    depends_on:
      weights:
        condition: service_completed_successfully
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    stop_grace_period: 40s
    restart: unless-stopped

  replica:
    profiles: ["scale"]
    image: reward-service:cpu
    build:
      context: .
      dockerfile: docker/Dockerfile
    command: ["serve"]
    environment: *service-env
    volumes:
      - weights:/weights:ro
      - cache:/cache
    depends_on:
      weights:
        condition: service_completed_successfully
    deploy:
      replicas: ${REWARD_REPLICAS:-2}
    stop_grace_period: 40s
    restart: unless-stopped

  nginx:
    profiles: ["scale"]
    image: nginx:1.27-alpine
    environment:
      # Docker's DNS returns every replica's address for "replica": nginx balances across them.
      REWARD_UPSTREAM_SERVERS: "server replica:8000 max_fails=2 fail_timeout=5s;"
      REWARD_MAX_BODY: "64m"
      REWARD_LISTEN: "8080"
    volumes:
      - ./docker/nginx/reward-service.conf.template:/etc/nginx/templates/default.conf.template:ro
    ports:
      - "${REWARD_PUBLISH_ADDRESS:-127.0.0.1}:${REWARD_NGINX_PORT:-8080}:8080"
    depends_on:
      - replica
    restart: unless-stopped

volumes:
  weights:
  cache:
