# bges image: the same image for the Ray head and worker nodes (docker/compose.yaml,
# cluster/cluster.yaml). Build from the repository root:
#
#   docker build -f docker/Dockerfile -t bges:0.2.0 .
#
# Headless: rollouts never render, so no GL libraries and no MUJOCO_GL are needed.
FROM python:3.11-slim

# rsync: the Ray cluster launcher syncs files into the container with it;
# openssh-client: the autoscaler on a launcher-made head reaches worker nodes over ssh;
# procps: ps/pkill used by `ray stop`.
RUN apt-get update \
    && apt-get install -y --no-install-recommends rsync openssh-client procps \
    && rm -rf /var/lib/apt/lists/*

# Non-root user; the virtualenv belongs to it, so setup commands can pip install.
ARG USER=bges
ARG UID=1000
RUN useradd --create-home --uid "${UID}" --shell /bin/bash "${USER}" \
    && python -m venv /opt/venv \
    && chown -R "${USER}:${USER}" /opt/venv
ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    RAY_USAGE_STATS_ENABLED=0
USER ${USER}
# runs/: where `bges-train --out /home/bges/runs/...` writes (a volume in compose.yaml)
RUN mkdir -p /home/${USER}/runs
WORKDIR /home/${USER}

# Ray must be the same version on every node and on the machine that submits jobs.
ARG RAY_VERSION=2.61.0

# Dependencies first, in a layer of their own: it is rebuilt only when pyproject.toml or
# constraints.txt change, so a source edit does not reinstall Ray and MuJoCo. The list is
# read from pyproject.toml (one source), pinned by constraints.txt and Ray's version.
WORKDIR /home/${USER}/src
COPY --chown=${USER}:${USER} pyproject.toml constraints.txt ./
RUN pip install --upgrade pip \
    && python -c "import tomllib; print(*tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies'], sep='\n')" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt -c constraints.txt "ray[default]==${RAY_VERSION}"
# Then the project itself (no dependency resolution: they are all there). Only what the
# package needs is copied; Ray jobs ship the current code on top with their working_dir.
COPY --chown=${USER}:${USER} README.md LICENSE ./
COPY --chown=${USER}:${USER} bges ./bges
COPY --chown=${USER}:${USER} workers ./workers
RUN pip install --no-deps .
WORKDIR /home/${USER}
# the installed package imports (from site-packages, not from ./src)
RUN python -c "import bges.cli, workers.driver, ray; print('bges ok, ray', ray.__version__)"

# 6379 GCS, 8265 dashboard + job API, 10001 Ray Client
EXPOSE 6379 8265 10001

CMD ["bash"]
