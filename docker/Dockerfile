# syntax=docker/dockerfile:1.7
# CPU image of reward-service. Build from the repository root:
#   docker build -f docker/Dockerfile -t reward-service:cpu .
# Weights are never baked in: mount them at /weights (compose's `weights` service fetches them).

ARG PYTHON_VERSION=3.11
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu

FROM python:${PYTHON_VERSION}-slim AS builder
ARG TORCH_VERSION
ARG TORCH_INDEX_URL
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
# 1) dependencies (cached until pyproject.toml changes): torch from its own index first, so
#    pip never resolves an unpinned CUDA build, then the rest from a stub of the package.
RUN pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"
COPY pyproject.toml README.md /src/
RUN mkdir -p /src/reward_service && touch /src/reward_service/__init__.py \
    && pip install /src && pip uninstall -y reward-service
# 2) the code
COPY reward_service /src/reward_service
RUN pip install --no-deps /src

FROM python:${PYTHON_VERSION}-slim AS runtime
LABEL org.opencontainers.image.title="reward-service" \
      org.opencontainers.image.description="COPL focal rewards from MineCLIP over HTTP (CPU)" \
      org.opencontainers.image.licenses="MIT" \
      org.opencontainers.image.source="https://github.com/example/reward-service"
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --uid 10001 --create-home --shell /usr/sbin/nologin app \
    && mkdir -p /weights /cache && chown app:app /weights /cache
COPY --from=builder /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    REWARD_SERVICE_HOST=0.0.0.0 \
    REWARD_SERVICE_PORT=8000 \
    REWARD_SERVICE_CACHE_DIR=/cache \
    REWARD_SERVICE_CHECKPOINT=/weights/attn.pth
VOLUME ["/weights", "/cache"]
USER app
EXPOSE 8000
# Readiness, not liveness: 200 once the weights are loaded and the vocabulary is warm. The start
# period covers loading a 634 MB checkpoint and a cold text cache (~30 s on 2 CPU cores).
HEALTHCHECK --interval=10s --timeout=3s --start-period=180s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2).status != 200)"]
# Exec form: SIGTERM reaches the server, which drains in-flight requests before exiting.
ENTRYPOINT ["reward-service"]
CMD ["serve"]
