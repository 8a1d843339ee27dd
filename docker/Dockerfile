# CPU image of reward-service. Build from the repository root:
#   docker build -f docker/Dockerfile -t reward-service:cpu .
# Where download.pytorch.org is unreachable, give any index that serves torch and put the CPU
# wheel on pip's find-links (or an index that has it), e.g.
#   docker build --build-arg TORCH_INDEX_URL=https://pypi.org/simple ...
# Weights are never baked in: mount them at /weights (compose's `weights` service fetches them);
# docker/Dockerfile.baked is the opt-in image with a verified attn.pth inside.
# No `# syntax=` line: nothing here needs a newer Dockerfile frontend than the one built into
# the engine, so the build works with BuildKit offline and with the legacy builder.

ARG PYTHON_VERSION=3.11
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu

FROM python:${PYTHON_VERSION}-slim AS builder
ARG TORCH_VERSION
ARG TORCH_INDEX_URL
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
# 1) dependencies, cached until pyproject.toml changes: torch from its own index first, so pip
#    never resolves an unpinned CUDA build, then the project's dependency list read from
#    pyproject.toml. No stub package is built: a stub's build/ directory outlived it and its
#    empty __init__.py was installed instead of the real one.
RUN pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"
COPY pyproject.toml /src/
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('/src/pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt
# 2) the code, built from a clean copy; the build fails here if the installed package is broken.
COPY README.md /src/
COPY reward_service /src/reward_service
RUN pip install --no-deps /src && rm -rf /src \
    && python -c "import reward_service, torch; print('reward-service', reward_service.__version__, 'torch', torch.__version__)" \
    && reward-service --help > /dev/null

FROM python:${PYTHON_VERSION}-slim AS runtime
LABEL org.opencontainers.image.title="reward-service" \
      org.opencontainers.image.description="COPL focal rewards from MineCLIP over HTTP (CPU)" \
      org.opencontainers.image.licenses="MIT" \
      org.opencontainers.image.source="https://github.com/example/reward-service"
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --uid 10001 --create-home --shell /usr/sbin/nologin app \
    && mkdir -p /weights /cache && chown app:app /weights /cache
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
# period covers loading a 634 MB checkpoint and a cold text cache on a small, busy CPU; it costs
# nothing where start-up is fast (the first success ends it).
HEALTHCHECK --interval=10s --timeout=3s --start-period=600s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2).status != 200)"]
# Exec form: SIGTERM reaches the server, which drains in-flight requests before exiting.
ENTRYPOINT ["reward-service"]
CMD ["serve"]
# Last, so that a code change rebuilds one layer of the runtime stage, not every one after it.
COPY --from=builder /opt/venv /opt/venv
