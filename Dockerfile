# teleop runtime image: the project installed (non-editable) in /opt/venv.
#
#   docker build -t teleop:latest .                 # with internet: python:3.11-slim-bookworm
#   docker/build-image.sh                           # no registry: local Debian base (docker/base/)
#
# Build args:
#   BASE_IMAGE            any Debian/Ubuntu-like image with python3.11 + venv
#   EXTRAS                optional-dependency groups to add, e.g. "test"
#   PIP_INDEX_URL, PIP_EXTRA_INDEX_URL, PIP_TRUSTED_HOST, HTTP(S)_PROXY, NO_PROXY
#                         only for machines that need them; used at build time
#                         only (the proxy ones are not kept in the image history).
# The image trusts whatever CA store its base has; it adds none of its own.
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

RUN useradd --create-home --uid 1000 --shell /bin/bash teleop \
    && python3 -m venv /opt/venv

# Dependencies: this layer depends on pyproject.toml only. The requirement list
# is generated from it (build-system.requires + project.dependencies + EXTRAS),
# so editing a .py file never re-downloads anything.
ARG EXTRAS=
COPY pyproject.toml /tmp/teleop-deps/pyproject.toml
RUN python -c 'import sys, tomllib; m = tomllib.load(open(sys.argv[1], "rb")); \
opt = m["project"].get("optional-dependencies", {}); \
extras = [r for e in sys.argv[2].replace(",", " ").split() for r in opt[e]]; \
print("\n".join(m["build-system"]["requires"] + m["project"]["dependencies"] + extras))' \
        /tmp/teleop-deps/pyproject.toml "${EXTRAS}" > /tmp/teleop-deps/requirements.txt \
    && cat /tmp/teleop-deps/requirements.txt \
    && pip install -r /tmp/teleop-deps/requirements.txt \
    && pip check \
    && rm -rf /tmp/teleop-deps

# The project itself (no deps, no network: the build backend is already there).
COPY pyproject.toml README.md /opt/teleop-src/
COPY teleop /opt/teleop-src/teleop
COPY leader_site /opt/teleop-src/leader_site
COPY follower_site /opt/teleop-src/follower_site
COPY netem /opt/teleop-src/netem
RUN pip install --no-deps --no-build-isolation /opt/teleop-src \
    && rm -rf /opt/teleop-src

WORKDIR /app
COPY scenarios /app/scenarios
RUN mkdir -p /app/runs && chown teleop:teleop /app /app/runs

USER teleop
CMD ["teleop", "--help"]
