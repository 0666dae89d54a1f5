# CPU image of dclpp-dist: learner and actors. Build from the repository root:
#   docker build -f docker/Dockerfile -t dclpp-dist:cpu .
# (docker/Dockerfile.dockerignore keeps .venv, runs/ and .git out of the build context.)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    OPENBLAS_NUM_THREADS=1

# The CPU wheel first: a bare `torch==2.13.0` from PyPI resolves to the multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /app
COPY . /app
RUN pip install /app && dclpp-dist --version

VOLUME ["/runs"]
ENTRYPOINT ["dclpp-dist"]
CMD ["--help"]
