# The networked co-simulation on Docker Compose (docker-compose 1.29 and later): the netem proxy,
# which is the Zenoh router and the only container on both networks, the leader and the follower,
# each in its own container; then `report` assembles the run (metrics.json, trajectory.npz, the
# figures) once all three have finished.
#
#   make image                                   # teleop:latest, built offline (docker/build-image.sh)
#   make compose                                 # = the two lines below, as you
#   mkdir -p runs/compose
#   TELEOP_UID=$(id -u) TELEOP_GID=$(id -g) docker-compose up --exit-code-from report
#
# Every parameter is an environment variable (or a line of a .env file next to this one); the
# defaults follow ":-". Empty TELEOP_DURATION, TELEOP_SEED, TELEOP_PROFILE mean the scenario's.
# Outputs: TELEOP_RUN_DIR/{netem,leader,follower}/ and the assembled run in TELEOP_RUN_DIR; each
# `up` replaces the previous run there. The processes run as TELEOP_UID:TELEOP_GID (default
# 1000:1000, the image's user), who must be able to write TELEOP_RUN_DIR: create it first (if
# Docker creates it, it is root's).

x-teleop: &teleop
  image: ${TELEOP_IMAGE:-teleop:latest}
  init: true                     # tini as PID 1: SIGTERM reaches the process, zombies are reaped
  user: "${TELEOP_UID:-1000}:${TELEOP_GID:-1000}"
  environment:
    TELEOP_SCENARIO: ${TELEOP_SCENARIO:-scenarios/test_b.toml}
    TELEOP_CASE: ${TELEOP_CASE:-s2}
    TELEOP_SCHEME: ${TELEOP_SCHEME:-B}
    TELEOP_SETTING: ${TELEOP_SETTING:-}        # TELEOP_SCHEME's old name: refused, named (docker/service.sh)
    TELEOP_CLOCK: ${TELEOP_CLOCK:-realtime}
    TELEOP_RUN_ID: ${TELEOP_RUN_ID:-compose}
    TELEOP_DURATION: ${TELEOP_DURATION:-}
    TELEOP_SEED: ${TELEOP_SEED:-}
    TELEOP_PROFILE: ${TELEOP_PROFILE:-}
    TELEOP_LISTEN: ${TELEOP_LISTEN:-tcp/0.0.0.0:7447}
    TELEOP_CONNECT: ${TELEOP_CONNECT:-tcp/netem:7447}
    # Secured by default: mutual TLS, one certificate per process, access rules in the proxy.
    # The certificates come from `teleop certs TELEOP_CERTS --bundles` (make compose does it);
    # each container gets its own bundle (ca.pem and its pair) and nothing else. Empty: plain tcp.
    TELEOP_SECURE: ${TELEOP_SECURE-/certs}
    # Empty: the normal scheduler; N in 1..99: SCHED_FIFO at N, which the container's user may
    # only ask for where the Docker daemon grants it (an override file with `ulimits: rtprio: N`;
    # refused here: the daemon's own limit is lower). A refusal stops the run before it starts.
    TELEOP_RT_PRIORITY: ${TELEOP_RT_PRIORITY:-}

x-health: &health
  interval: 2s
  timeout: 5s
  retries: 3
  start_period: 120s             # kernels loading, peers joining: not yet a failure

services:
  netem:
    <<: *teleop
    command: ["teleop-service", "netem"]
    volumes:
      - ${TELEOP_RUN_DIR:-./runs/compose}:/runs
      - ${TELEOP_CERTS:-./runs/certs}/netem:/certs:ro
    networks: [leader_net, follower_net]
    healthcheck:
      <<: *health
      test: ["CMD", "teleop-service", "health", "netem"]

  leader:
    <<: *teleop
    command: ["teleop-service", "leader"]
    volumes:
      - ${TELEOP_RUN_DIR:-./runs/compose}:/runs
      - ${TELEOP_CERTS:-./runs/certs}/leader:/certs:ro
    depends_on: [netem]
    networks: [leader_net]
    healthcheck:
      <<: *health
      test: ["CMD", "teleop-service", "health", "leader"]

  follower:
    <<: *teleop
    command: ["teleop-service", "follower"]
    volumes:
      - ${TELEOP_RUN_DIR:-./runs/compose}:/runs
      - ${TELEOP_CERTS:-./runs/certs}/follower:/certs:ro
    depends_on: [netem]
    networks: [follower_net]
    healthcheck:
      <<: *health
      test: ["CMD", "teleop-service", "health", "follower"]

  report:
    <<: *teleop
    command: ["teleop-service", "report"]
    volumes:
      - ${TELEOP_RUN_DIR:-./runs/compose}:/runs
    network_mode: none           # it only reads the outputs
    depends_on:
      netem: {condition: service_completed_successfully}
      leader: {condition: service_completed_successfully}
      follower: {condition: service_completed_successfully}

  # The operator's console (not started by `up`): change the running proxy's profile, e.g.
  #   docker-compose run --rm operator teleop netem set --run-id compose --connect tcp/netem:7447 \
  #       --secure /certs --direction d2 constant:0.2
  operator:
    <<: *teleop
    profiles: ["tools"]
    command: ["teleop", "--help"]
    networks: [follower_net]
    volumes:
      - ${TELEOP_CERTS:-./runs/certs}/operator:/certs:ro

  # Parameter studies (docs/studies.md): a Dask scheduler and N workers on the one image, started
  # only with the profile; the host submits studies to the published port, 127.0.0.1 only:
  #   TELEOP_UID=$(id -u) TELEOP_GID=$(id -g) docker-compose --profile study up -d --scale worker=2 scheduler worker
  #   teleop study scenarios/studies/dropout.toml --out runs/dropout --cluster tcp://127.0.0.1:8786
  #   docker-compose --profile study down
  # A worker needs nothing but the image: the runs arrive whole (resolved on the host), results go
  # back through the scheduler, the kernels come compiled in the image's cache.
  scheduler:
    <<: *teleop
    profiles: ["study"]
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    ports: ["127.0.0.1:${TELEOP_STUDY_PORT:-8786}:8786"]
    networks: [study_net]

  worker:
    <<: *teleop
    profiles: ["study"]
    # One single-threaded worker process per container: a run is one compiled call holding a core;
    # --scale worker=N gives N of them.
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1", "--no-dashboard"]
    # Only this (a worker reads no TELEOP_* variable): glibc's malloc parameters with which a worker
    # keeps the memory its runs free for the next run, instead of faulting it in again each run
    # (teleop/studies/heap.py; they replace the nanny's MALLOC_TRIM_THRESHOLD_, with which every
    # run mapped its arrays anew). The 256 MB mmap threshold needs glibc 2.35 or later (this
    # image's Debian 12 has 2.36; docs/studies.md).
    environment:
      DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON: "{'MALLOC_ARENA_MAX': 1, 'MALLOC_MMAP_THRESHOLD_': 268435456, 'MALLOC_TRIM_THRESHOLD_': 536870912}"
    depends_on: [scheduler]
    networks: [study_net]

# Two networks, one per site; only netem joins both, so no state can bypass the impairment.
# Internal: no route out of this machine (docker/compose.split.yml opens them for two hosts).
networks:
  leader_net:
    internal: true
  follower_net:
    internal: true
  study_net: {}                  # not internal: the scheduler's port is published to the host
