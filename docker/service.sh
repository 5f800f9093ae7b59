#!/bin/sh
# Entry point of the Docker Compose services (installed in the image as teleop-service): maps the
# TELEOP_* environment that docker-compose.yml sets (with its defaults) to the flags every program
# takes, and execs the program, so that tini (`init: true`) forwards SIGTERM to it directly.
#
#   teleop-service netem | leader | follower    run that process; its outputs go to $TELEOP_OUT/<name>,
#                                                which is emptied first (each run replaces the last)
#   teleop-service report                        teleop assemble $TELEOP_OUT: metrics.json, trajectory.npz
#                                                and the figures next to the three outputs
#   teleop-service health netem | leader | follower    the health check (python -m teleop.apps.health)
#
# Required: TELEOP_SCENARIO, TELEOP_CASE, TELEOP_SCHEME, TELEOP_CLOCK, TELEOP_RUN_ID,
# TELEOP_LISTEN (netem), TELEOP_CONNECT (sites). Optional, empty = the scenario's value:
# TELEOP_DURATION [s], TELEOP_SEED, TELEOP_PROFILE (an inline delay profile for both directions,
# e.g. constant:0.2), TELEOP_SECURE (a certificate directory in the container: mutual TLS and the
# access rules; the compose file mounts each process's own bundle at /certs; empty: --insecure,
# plain tcp, warned about), TELEOP_RT_PRIORITY
# (SCHED_FIFO at that priority, where the container is allowed it).
# TELEOP_OUT defaults to /runs, where the host directory is mounted.
set -eu

role=${1:?usage: teleop-service netem|leader|follower|report|health PROCESS}
out=${TELEOP_OUT:-/runs}
if [ -n "${TELEOP_SETTING:-}" ]; then   # the old name, refused: a run of another scheme than asked is worse than none
    echo "teleop-service: TELEOP_SETTING is now called TELEOP_SCHEME" >&2
    exit 2
fi

run_flags() {
    flags="--scenario ${TELEOP_SCENARIO:?} --case ${TELEOP_CASE:?} --scheme ${TELEOP_SCHEME:?}"
    flags="$flags --clock ${TELEOP_CLOCK:?} --run-id ${TELEOP_RUN_ID:?} --out $out/$role"
    if [ -n "${TELEOP_DURATION:-}" ]; then flags="$flags --duration $TELEOP_DURATION"; fi
    if [ -n "${TELEOP_SEED:-}" ]; then flags="$flags --seed $TELEOP_SEED"; fi
    if [ -n "${TELEOP_SECURE:-}" ]; then flags="$flags --secure $TELEOP_SECURE"; else flags="$flags --insecure"; fi
    if [ -n "${TELEOP_RT_PRIORITY:-}" ]; then flags="$flags --rt-priority $TELEOP_RT_PRIORITY"; fi
    if [ -n "${TELEOP_PROFILE:-}" ]; then
        flags="$flags --set delay.d1=$TELEOP_PROFILE --set delay.d2=$TELEOP_PROFILE"
    fi
    printf '%s' "$flags"
}

fresh() {  # a clean output directory for this process; the leader also drops the last run's results
    rm -rf "${out:?}/$role"
    mkdir -p "$out/$role"
    if [ "$role" = leader ]; then
        rm -f "$out/metrics.json" "$out/trajectory.npz" "$out"/*.png
    fi
}

case $role in
netem)
    # `docker start` of a killed proxy reuses its container, whose /tmp survives: a restart
    # within the run keeps the outputs so far (the proxy logs to messages.1.csv, ...).
    if [ ! -e /tmp/teleop-netem-started ]; then fresh; fi
    touch /tmp/teleop-netem-started
    # shellcheck disable=SC2046  # the flags are words without spaces (names, paths, profiles)
    exec python -m netem $(run_flags) --listen "${TELEOP_LISTEN:?}"
    ;;
leader | follower)
    fresh
    # shellcheck disable=SC2046
    exec python -m "${role}_site" $(run_flags) --connect "${TELEOP_CONNECT:?}"
    ;;
report)
    exec teleop assemble "$out"
    ;;
health)
    process=${2:?usage: teleop-service health netem|leader|follower}
    # NUMBA_CACHE_DIR set: importing teleop skips keying the kernel cache (the check compiles nothing).
    export NUMBA_CACHE_DIR=/tmp/teleop-health-unused
    if [ "$process" = netem ]; then
        exec python -m teleop.apps.health netem --listen "${TELEOP_LISTEN:?}"
    fi
    exec python -m teleop.apps.health "$process" --out "$out/$process"
    ;;
*)
    echo "teleop-service: unknown role '$role' (netem, leader, follower, report, health)" >&2
    exit 2
    ;;
esac
