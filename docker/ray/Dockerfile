# The reward-service CUDA image plus Ray Serve, for KubeRay (rayservice.yaml) and `ray start`
# clusters. Build the base first: docker build -f docker/Dockerfile.cuda -t reward-service:cuda .
#   docker build -f docker/ray/Dockerfile -t reward-service:ray .
ARG BASE_IMAGE=reward-service:cuda
ARG RAY_VERSION=2.60.0
FROM ${BASE_IMAGE}
ARG RAY_VERSION
USER root
RUN pip install --no-cache-dir "ray[serve]==${RAY_VERSION}" "pyarrow>=14"
USER app
# KubeRay runs its own commands (ray start ...) in this image; no reward-service entrypoint.
ENTRYPOINT []
