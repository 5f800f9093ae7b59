# teleop runtime image: the project installed (non-editable) in /opt/venv,
# scenarios in /app/scenarios, run as the non-root user "teleop" (uid 1000).
#
#   docker build -t teleop:latest .     # with internet: FROM python:3.11-slim-bookworm
#   docker/build-image.sh               # no registry: local Debian base from docker/base/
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
# Few steps follow the big dependency layer on purpose: on this engine
# (fuse-overlayfs, legacy builder) every step above it costs seconds.
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}

ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ARG PIP_TRUSTED_HOST

ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:${PATH} \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg
WORKDIR /app
CMD ["teleop", "--help"]

RUN useradd --create-home --uid 1000 --shell /bin/bash teleop \
    && mkdir -p /opt/venv /app/runs \
    && chown teleop:teleop /opt/venv /app /app/runs
USER teleop
RUN python3 -m venv /opt/venv

# Dependencies: this layer depends on pyproject.toml only. The requirement list
# is generated from it (build-system.requires + project.dependencies + EXTRAS),
# so editing a .py file never re-downloads anything.
ARG EXTRAS=
COPY --chown=teleop:teleop pyproject.toml /tmp/teleop-deps/pyproject.toml
RUN python -c 'import sys, tomllib; m = tomllib.load(open(sys.argv[1], "rb")); \
opt = m["project"].get("optional-dependencies", {}); \
extras = [r for e in sys.argv[2].replace(",", " ").split() for r in opt[e]]; \
print("\n".join(m["build-system"]["requires"] + m["project"]["dependencies"] + extras))' \
        /tmp/teleop-deps/pyproject.toml "${EXTRAS}" > /tmp/teleop-deps/requirements.txt \
    && cat /tmp/teleop-deps/requirements.txt \
    && pip install -r /tmp/teleop-deps/requirements.txt \
    && pip check \
    && rm -rf /tmp/teleop-deps

# The project itself: no deps, no network (the build backend is already in the
# venv), non-editable; the source copy is removed, the scenarios are kept.
COPY --chown=teleop:teleop . /tmp/teleop-src
RUN pip install --no-deps --no-build-isolation /tmp/teleop-src \
    && if [ -d /tmp/teleop-src/scenarios ]; then mv /tmp/teleop-src/scenarios /app/scenarios; \
       else mkdir /app/scenarios; fi \
    && rm -rf /tmp/teleop-src
