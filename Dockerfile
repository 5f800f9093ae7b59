# teleop runtime image: the project installed (non-editable) in /opt/venv,
# scenarios in /app/scenarios, run as the non-root user "teleop" (uid 1000).
#
#   docker build -t teleop:latest .     # with internet: FROM python:3.11-slim-bookworm
#   docker/build-image.sh               # no registry: local Debian base from docker/base/
#                                       # (make image); docker-compose.yml runs it (README)
#
# Build args:
#   BASE_IMAGE   any Debian-like image with python3.11 and the venv module
#   EXTRAS       optional-dependency groups to install too, e.g. "test"
#   PIP_INDEX_URL, PIP_EXTRA_INDEX_URL, PIP_TRUSTED_HOST, HTTP(S)_PROXY, NO_PROXY
#                only for machines that need them, only at build time. The proxy
#                ones stay out of `docker history`; the PIP_* ones do not, so
#                never put credentials in them.
# The image trusts whatever CA store its base image has and adds none itself.
#
# The build context is whitelisted in .dockerignore (packages, scenarios,
# pyproject.toml, README.md): a new top-level package needs a line there too.
# Few steps come after the big dependency layer on purpose: on this engine
# (fuse-overlayfs, legacy builder) each step stacked on it costs 2-5 s.
ARG BASE_IMAGE=python:3.11-slim-bookworm

# Stage 1: the requirement list, generated from pyproject.toml
# (build-system.requires + project.dependencies + EXTRAS). The dependency layer
# below is keyed on this list's content, not on pyproject.toml, so editing the
# pytest or tool settings there re-runs only this cheap stage.
FROM ${BASE_IMAGE} AS requirements
ARG EXTRAS=
COPY pyproject.toml /tmp/pyproject.toml
RUN python3 -c 'import sys, tomllib; m = tomllib.load(open(sys.argv[1], "rb")); \
opt = m["project"].get("optional-dependencies", {}); \
extras = [r for e in sys.argv[2].replace(",", " ").split() for r in opt[e]]; \
print("\n".join(m["build-system"]["requires"] + m["project"]["dependencies"] + extras))' \
        /tmp/pyproject.toml "${EXTRAS}" > /tmp/requirements.txt

# Stage 2: the image.
FROM ${BASE_IMAGE}

ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ARG PIP_TRUSTED_HOST

ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:${PATH} \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    XDG_CACHE_HOME=/opt/teleop-cache \
    MPLCONFIGDIR=/opt/teleop-cache/matplotlib
WORKDIR /app
CMD ["teleop", "--help"]

RUN useradd --create-home --uid 1000 --shell /bin/bash teleop \
    && mkdir -p /opt/venv /app/runs /opt/teleop-cache \
    && chown teleop:teleop /opt/venv /app /app/runs /opt/teleop-cache
USER teleop
RUN python3 -m venv /opt/venv

# Dependencies: a cached layer unless the requirement list itself changes, so
# editing a .py file (or pyproject's tool settings) never re-downloads anything.
COPY --from=requirements --chown=teleop:teleop /tmp/requirements.txt /tmp/teleop-requirements.txt
RUN cat /tmp/teleop-requirements.txt \
    && pip install -r /tmp/teleop-requirements.txt \
    && pip check \
    && rm /tmp/teleop-requirements.txt

# The project itself: no deps, no network (the build backend is already in the
# venv), non-editable; the source copy is removed, the scenarios are kept, and
# docker/service.sh becomes teleop-service (the Compose services' entry point).
# Then the Numba kernels (and matplotlib's font cache) are compiled once, here,
# by `teleop compile` (a short in-process run and, beside it, a short lockstep
# launch: proxy, both sites, assembly), into /opt/teleop-cache (XDG_CACHE_HOME):
# a container loads them instead of compiling at every start. Open to every uid,
# since Compose may run the services as the host's user (TELEOP_UID).
COPY --chown=teleop:teleop . /tmp/teleop-src
RUN pip install --no-deps --no-build-isolation /tmp/teleop-src \
    && if [ -d /tmp/teleop-src/scenarios ]; then mv /tmp/teleop-src/scenarios /app/scenarios; \
       else mkdir /app/scenarios; fi \
    && install -m 0755 /tmp/teleop-src/docker/service.sh /opt/venv/bin/teleop-service \
    && rm -rf /tmp/teleop-src \
    && teleop compile scenarios/test_b.toml \
    && chmod -R a+rwX /opt/teleop-cache
