# CPU image of dclpp-dist: router, learner and actors. Build it with docker/build.sh (see
# docker/README.md), or from the repository root:
#   docker build -f docker/Dockerfile -t dclpp-dist:cpu .
# Build arguments: BASE_IMAGE (any image with python3 >= 3.10 and its venv module; default the
# public python:3.11-slim), PIP_SOURCE=index (PyPI + the CPU torch index, as a user builds) or
# wheelhouse (offline: only the wheels in docker/wheelhouse/, made by `docker/build.sh --offline`).
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
ARG PIP_SOURCE=index
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
# A venv of our own: the same on every base, and Debian's python3 refuses `pip install` (PEP 668).
RUN python3 -m venv /opt/venv
COPY docker/wheelhouse/ /wheels/
# The CPU wheel first: a bare `torch==2.13.0` from PyPI resolves to the multi-GB CUDA build.
RUN if [ "$PIP_SOURCE" = wheelhouse ]; then \
        /opt/venv/bin/pip install --no-index --find-links /wheels torch==2.13.0; \
    else \
        /opt/venv/bin/pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu; \
    fi
COPY pyproject.toml README.md /src/
COPY dclpp_dist /src/dclpp_dist
RUN if [ "$PIP_SOURCE" = wheelhouse ]; then \
        /opt/venv/bin/pip install --no-index --find-links /wheels /src; \
    else \
        /opt/venv/bin/pip install /src; \
    fi

# The image itself: the venv only (no wheelhouse, no build leftovers).
FROM ${BASE_IMAGE}
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/venv/bin:$PATH \
    MPLBACKEND=Agg \
    OPENBLAS_NUM_THREADS=1
COPY --from=build /opt/venv /opt/venv
WORKDIR /app
COPY configs /app/configs
RUN dclpp-dist --version

# No VOLUME: it would give every container (router, each actor) an anonymous volume that outlives
# `compose down`; the learner mounts one for its run directory (compose.yaml: runs:/runs).
# Docker counts `docker kill` with the stop signal (or SIGKILL, or any signal when none is set) as
# a manual stop, which disables the restart policy; with it set, `docker kill -s SIGUSR1` is a crash.
STOPSIGNAL SIGTERM
ENTRYPOINT ["dclpp-dist"]
CMD ["--help"]
