# syntax=docker/dockerfile:1
#
# Two images from one file:
#   --target production : the onboard flight runtime (numpy-only policy, translator, downlink,
#                         update watcher). No compilers, no torch, no training code, no caches.
#   --target ground     : the whole pipeline (twin, PPO training, validation, bundling) for a
#                         workstation or cluster node.
#
# Cross-build for the satellite's ARM computer with buildx and QEMU:
#   docker buildx build --platform linux/arm64 --target production -t flight:arm64 .
ARG PYTHON_VERSION=3.11

# ---------------------------------------------------------------- builder (flight runtime)
FROM python:${PYTHON_VERSION}-slim AS builder
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
# Only the onboard packages enter the build context of the flight wheel: the production image
# cannot contain ground code because it never sees it.
COPY pyproject.toml README.md ./
COPY schemas/ schemas/
COPY flight_bundle/ flight_bundle/
RUN pip wheel --wheel-dir /wheels .

# ---------------------------------------------------------------- production (onboard)
FROM python:${PYTHON_VERSION}-slim AS production
ARG APP_UID=10001
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    FLIGHT_BUNDLE_HEARTBEAT=/tmp/flight-bundle.heartbeat
COPY --from=builder /wheels /wheels
# The ground console script is removed: its package is not in this image.
RUN pip install --no-index --find-links=/wheels /wheels/*.whl \
    && rm -rf /wheels /usr/local/bin/pipeline \
    && useradd --uid "${APP_UID}" --no-create-home --shell /usr/sbin/nologin flight \
    && mkdir -p /bundle /exchange /outbox \
    && chown flight /exchange /outbox
# The bundle is mounted read-only at /bundle (or baked into a derived image: FROM this,
# COPY bundle/ /bundle/). Updates arrive in /exchange; downlink packets leave from /outbox.
USER ${APP_UID}
VOLUME ["/exchange", "/outbox"]
EXPOSE 5005/udp 5005/tcp
HEALTHCHECK --interval=60s --timeout=10s --start-period=30s --retries=3 \
    CMD ["flight-bundle", "health", "--max-age", "300"]
ENTRYPOINT ["flight-bundle", "serve"]
CMD ["/bundle", "--telemetry", "udp:0.0.0.0:5005", "--exchange", "/exchange", "--outbox", "/outbox"]

# ---------------------------------------------------------------- ground (pipeline)
FROM python:${PYTHON_VERSION}-slim AS ground
# A CPU-only torch keeps this image a few hundred MB instead of several GB: point
# TORCH_INDEX_URL at PyTorch's CPU wheel index when building on x86_64.
ARG TORCH_INDEX_URL=
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 MPLBACKEND=Agg
WORKDIR /work
COPY pyproject.toml README.md ./
COPY schemas/ schemas/
COPY twin/ twin/
COPY pipeline/ pipeline/
COPY flight_bundle/ flight_bundle/
COPY missions/ missions/
# The project's own pyproject.toml pins what matters (torch==2.13.0); hadolint cannot see that.
# hadolint ignore=DL3013
RUN if [ -n "${TORCH_INDEX_URL}" ]; then pip install --index-url "${TORCH_INDEX_URL}" torch==2.13.0; fi \
    && pip install ".[ground]" \
    && useradd --uid 10001 --create-home ground && chown -R ground /work
USER 10001
ENTRYPOINT ["pipeline"]
CMD ["--help"]
