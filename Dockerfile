# uavmec: one image for every service of the distributed runtime (router, twin, cloud, agents, recorder).
#   docker build -t uavmec .            (docker compose builds it from docker-compose.yml)
# CPU only: torch comes from the PyTorch CPU wheel index first, so that `pip install .` resolves
# against it instead of pulling a CUDA build (gigabytes). Pin it with --build-arg TORCH_VERSION=2.x.y.
FROM python:3.11-slim

ARG TORCH_VERSION=""
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    UAVMEC_LOG=INFO

RUN pip install --index-url "${TORCH_INDEX}" "torch${TORCH_VERSION:+==${TORCH_VERSION}}"

# The whole build context, as .dockerignore filters it (no tests, docs, runs, virtual environments):
# every package pyproject.toml's [tool.setuptools.packages.find] names comes along, new ones too.
WORKDIR /src
COPY . .
RUN pip install . && rm -rf /src/build

# An unprivileged user; /data (recordings, models, reports) is the compose file's volume.
RUN useradd --create-home --uid 1000 uavmec && mkdir -p /data && chown uavmec:uavmec /data
USER uavmec
WORKDIR /data
VOLUME ["/data"]
EXPOSE 7447

# Every service's command is a `uavmec ...` line (docker-compose.yml); alone, the image shows the help.
CMD ["uavmec", "--help"]
