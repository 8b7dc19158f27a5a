# Two images from one file:
#   --target production : the onboard flight runtime (numpy-only policy, translator, downlink,
#                         update watcher). No compilers, no pip, no torch, no training code.
#   --target ground     : the whole pipeline (twin, PPO training, validation, bundling) for a
#                         workstation or cluster node.
#
# Online, a plain `docker build --target production .` fetches the wheels from the index.
# Offline (`make image`, container/build.py), the host downloads them into container/wheels/
# and the build runs with `--network=none --build-arg PIP_NO_INDEX=1`.
#
# Cross-build for the satellite's ARM computer with buildx and QEMU:
#   docker buildx build --platform linux/arm64 --target production -t flight:arm64 .
ARG PYTHON_VERSION=3.11
# Another base of the same Python (container/build.py passes an arm64 stand-in's tag).
ARG BASE_IMAGE=python:${PYTHON_VERSION}-slim

# ---------------------------------------------------------------- onboard venv (builder)
FROM ${BASE_IMAGE} AS builder
# 0: use the index (plus the wheelhouse); 1: the wheelhouse only (offline builds).
ARG PIP_NO_INDEX=0
# The onboard wheel set for the target's platform (container/build.py fills it).
ARG WHEELHOUSE=container/wheels/onboard
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_FIND_LINKS=/wheelhouse
WORKDIR /src
# Only the onboard packages enter this stage: the production image cannot contain ground code
# because it never sees it. The wheelhouse holds the onboard dependency set only.
COPY ${WHEELHOUSE}/ /wheelhouse/
COPY pyproject.toml README.md ./
COPY schemas/ schemas/
COPY flight_bundle/ flight_bundle/
# A venv, not the system interpreter: the same steps work on the official base (pip in
# /usr/local) and on a Debian-built one (no system pip). pip and setuptools leave the venv at
# the end: nothing in the image can install anything.
RUN python -m venv /opt/venv \
    && /opt/venv/bin/python -m pip wheel --wheel-dir /wheels . \
    && /opt/venv/bin/python -m pip install --no-index --find-links=/wheels /wheels/*.whl \
    && rm -f /opt/venv/bin/pipeline \
    && /opt/venv/bin/python -m pip uninstall --yes pip setuptools \
    && mkdir -p /skel/bundle /skel/exchange /skel/outbox

# ---------------------------------------------------------------- production (onboard)
FROM ${BASE_IMAGE} AS production
ARG APP_UID=10001
ENV PATH=/opt/venv/bin:$PATH PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    FLIGHT_BUNDLE_HEARTBEAT=/tmp/flight-bundle.heartbeat
COPY --from=builder /opt/venv /opt/venv
# Mount points; the runtime user (numeric: no passwd entry is needed) owns the two it writes.
COPY --from=builder --chown=${APP_UID}:${APP_UID} /skel/ /
# The bundle is mounted read-only at /bundle (or baked into a derived image: FROM this,
# COPY bundle/ /bundle/). Updates arrive in /exchange; downlink packets leave from /outbox.
USER ${APP_UID}:${APP_UID}
VOLUME ["/exchange", "/outbox"]
EXPOSE 5005/udp 5005/tcp
HEALTHCHECK --interval=60s --timeout=10s --start-period=30s --retries=3 \
    CMD ["flight-bundle", "health", "--max-age", "300"]
ENTRYPOINT ["flight-bundle", "serve"]
CMD ["/bundle", "--telemetry", "udp:0.0.0.0:5005", "--exchange", "/exchange", "--outbox", "/outbox"]
# The project version and git revision, last: a new commit relabels without rebuilding a layer.
ARG VERSION=unknown
ARG REVISION=unknown
LABEL org.opencontainers.image.title="cubesat-rl-pipeline flight runtime" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.revision="${REVISION}" \
      org.opencontainers.image.description="flight-bundle serve: the onboard runtime of a flight bundle"

# ---------------------------------------------------------------- ground (pipeline)
FROM ${BASE_IMAGE} AS ground
ARG PIP_NO_INDEX=0
# A CPU-only torch keeps this image a few hundred MB instead of several GB: point
# TORCH_INDEX_URL at PyTorch's CPU wheel index when building online on x86_64 (offline, the
# wheelhouse holds the CPU wheel).
ARG TORCH_INDEX_URL=
ENV PATH=/opt/venv/bin:$PATH PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_FIND_LINKS=/wheelhouse MPLBACKEND=Agg
WORKDIR /work
COPY pyproject.toml README.md ./
COPY schemas/ schemas/
COPY twin/ twin/
COPY pipeline/ pipeline/
COPY flight_bundle/ flight_bundle/
COPY missions/ missions/
# The wheelhouse is bind-mounted for the install only, so its files never become a layer.
# The project's own pyproject.toml pins what matters (torch==2.13.0); hadolint cannot see that.
# hadolint ignore=DL3013
RUN --mount=type=bind,source=container/wheels/ground,target=/wheelhouse \
    python -m venv /opt/venv \
    && if [ -n "${TORCH_INDEX_URL}" ]; then \
         /opt/venv/bin/pip install --index-url "${TORCH_INDEX_URL}" torch==2.13.0; fi \
    && /opt/venv/bin/pip install ".[ground]" \
    && chown -R 10001:10001 /work
USER 10001:10001
ENTRYPOINT ["pipeline"]
CMD ["--help"]
ARG VERSION=unknown
ARG REVISION=unknown
LABEL org.opencontainers.image.title="cubesat-rl-pipeline ground pipeline" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.revision="${REVISION}"
