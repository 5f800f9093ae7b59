#!/usr/bin/env bash
# Build the teleop base image (Debian bookworm + python3) without a container
# registry: debootstrap a root filesystem from the Debian mirror this machine's
# apt uses, copy the machine's CA bundle in, and `docker import` it.
#
#   docker/base/build-base.sh      -> prints the image reference on stdout
#                                      (e.g. teleop-base:0123456789ab); all
#                                      progress goes to stderr.
#
# The tag is a hash of the recipe: this script, the CA bundle and extra CA
# certificates it copies in, and the apt mirror settings it reads. When an
# image with that tag exists it is reused (no rebuild). Either way it is also
# tagged teleop-base:latest.
#
# Root is needed only to build (debootstrap): reusing the image works as any user who can
# talk to Docker. Not root, a build re-runs this script under passwordless sudo, or stops.
#
# Environment overrides (all optional):
#   TELEOP_BASE_REPO        image repository name        (default teleop-base)
#   TELEOP_CA_BUNDLE        CA bundle to copy in         (default /etc/ssl/certs/ca-certificates.crt)
#   DEBIAN_MIRROR           Debian mirror URI            (default: from /etc/apt sources)
#   DEBIAN_SECURITY_MIRROR  Debian security mirror URI   (default: from /etc/apt sources)
#   TELEOP_BASE_REBUILD=1   rebuild even if the tagged image exists
set -euo pipefail

t_start=$(date +%s.%N)
log() { printf '[build-base] %s\n' "$*" >&2; }
die() { printf '[build-base] ERROR: %s\n' "$*" >&2; exit 1; }
elapsed() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }

SELF="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/$(basename "${BASH_SOURCE[0]}")"
REPO="${TELEOP_BASE_REPO:-teleop-base}"
SUITE=bookworm
# python3 of bookworm is 3.11. iproute2/procps are for tests (ip, ss, ps, pkill).
PACKAGES=python3,python3-venv,python3-pip,ca-certificates,iproute2,procps
CA_BUNDLE="${TELEOP_CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}"
EXTRA_CA_DIR=/usr/local/share/ca-certificates
KEYRING=/usr/share/keyrings/debian-archive-keyring.gpg

[ -r "$CA_BUNDLE" ] || die "CA bundle $CA_BUNDLE not readable"
docker info >/dev/null 2>&1 || die "docker daemon not reachable (is dockerd running? try 'docker info')"

# --- apt mirror configuration, as the machine's apt uses it -----------------
# Reads deb822 (*.sources) and one-line (sources.list, *.list) entries and
# picks the first URI serving "$SUITE" and the first serving "$SUITE-security".
apt_source_files() {
    local f
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources; do
        [ -f "$f" ] && printf '%s\n' "$f"
    done
}
find_mirror() {  # $1 = suite wanted
    local f
    apt_source_files | while read -r f; do
        case "$f" in
        *.sources)
            awk -v want="$1" '
                function flush() {
                    if (types ~ /(^| )deb( |$)/ && enabled !~ /^(no|false)$/ && uris != "") {
                        n = split(suites, s, " ")
                        for (i = 1; i <= n; i++) if (s[i] == want && !found) { split(uris, u, " "); print u[1]; found = 1 }
                    }
                    types = uris = suites = enabled = ""
                }
                /^[ \t]*#/ { next }
                /^[ \t]*$/ { flush(); next }
                { key = tolower($1); sub(/:$/, "", key); $1 = ""; sub(/^ +/, "")
                  if (key == "types") types = $0
                  else if (key == "uris") uris = $0
                  else if (key == "suites") suites = $0
                  else if (key == "enabled") enabled = tolower($0) }
                END { flush() }' "$f"
            ;;
        *)
            # deb [opts] URI suite components...
            sed -e 's/#.*//' -e 's/\[[^]]*\]//' "$f" |
                awk -v want="$1" '$1 == "deb" && $3 == want && !found { print $2; found = 1 }'
            ;;
        esac
    done | awk 'NR == 1'
}
MIRROR="${DEBIAN_MIRROR:-$(find_mirror "$SUITE")}"
MIRROR="${MIRROR:-http://deb.debian.org/debian}"
SECURITY_MIRROR="${DEBIAN_SECURITY_MIRROR:-$(find_mirror "$SUITE-security")}"
SECURITY_MIRROR="${SECURITY_MIRROR:-http://deb.debian.org/debian-security}"
# apt settings that decide whether the mirror's Release files are accepted
# (a snapshot mirror needs Check-Valid-Until "false"); carried into the image.
APT_CONF="$(apt-config dump 2>/dev/null | grep -E '^Acquire::(Check-Valid-Until|Check-Date) ' || true)"
# A proxy configured for apt (not part of the recipe hash, not copied in).
apt_proxy="$(apt-config dump 2>/dev/null | sed -n 's/^Acquire::http::Proxy "\(.*\)";$/\1/p' | awk 'NR == 1')"
if [ -z "${http_proxy:-}" ] && [ -n "$apt_proxy" ] && [ "$apt_proxy" != DIRECT ]; then
    export http_proxy="$apt_proxy"
fi

extra_cas=()
if [ -d "$EXTRA_CA_DIR" ]; then
    while IFS= read -r -d '' f; do extra_cas+=("$f"); done \
        < <(find "$EXTRA_CA_DIR" -maxdepth 1 -type f -name '*.crt' -print0 | sort -z)
fi

# --- recipe hash & reuse -----------------------------------------------------
HASH="$(
    {
        cat "$SELF"
        printf 'suite=%s\nmirror=%s\nsecurity=%s\napt=%s\n' "$SUITE" "$MIRROR" "$SECURITY_MIRROR" "$APT_CONF"
        cat "$CA_BUNDLE"
        for f in "${extra_cas[@]}"; do printf '%s\n' "$(basename "$f")"; cat "$f"; done
    } | sha256sum | cut -c1-12
)"
IMAGE="$REPO:$HASH"

if [ "${TELEOP_BASE_REBUILD:-0}" != 1 ] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
    docker tag "$IMAGE" "$REPO:latest"
    log "reused existing image $IMAGE (tagged $REPO:latest) in $(elapsed "$t_start") s"
    printf '%s\n' "$IMAGE"
    exit 0
fi

# Only debootstrap needs root: reusing the image above does not. Not root: the same recipe
# again under passwordless sudo (its settings passed on explicitly: sudo resets the
# environment), or stop.
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        log "not root: running the build under sudo"
        pass=()
        for v in TELEOP_BASE_REPO TELEOP_CA_BUNDLE DEBIAN_MIRROR DEBIAN_SECURITY_MIRROR TELEOP_BASE_REBUILD \
                 TMPDIR http_proxy https_proxy no_proxy HTTP_PROXY HTTPS_PROXY NO_PROXY DOCKER_HOST; do
            if [ -n "${!v:-}" ]; then pass+=("$v=${!v}"); fi
        done
        exec sudo -n env "${pass[@]}" bash "$SELF"
    fi
    printf '[build-base] ERROR: %s\n' "must run as root, or with passwordless sudo, to build $IMAGE (debootstrap needs it); once built, it is reused without" >&2
    exit 3   # no base can be made here (build-image.sh tells this apart from a failed build)
fi

log "building $IMAGE: $SUITE from $MIRROR (security: $SECURITY_MIRROR)"

# --- debootstrap in a temp dir, always cleaned up ------------------------------
if ! command -v debootstrap >/dev/null 2>&1; then
    log "installing debootstrap"
    apt-get update -qq >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >&2
fi

WORK="$(mktemp -d "${TMPDIR:-/var/tmp}/teleop-base.XXXXXX")"
ROOTFS="$WORK/rootfs"
cleanup() {
    local rc=$? m
    # debootstrap may leave proc/sys (or a bind-mounted /dev) mounted on failure:
    # unmount everything under $WORK, deepest first, before deleting anything.
    awk -v w="$WORK/" 'index($2, w) == 1 { print $2 }' /proc/mounts | sort -r | while read -r m; do
        umount -l "$m" 2>/dev/null || true
    done
    rm -rf --one-file-system "$WORK"
    [ $rc -eq 0 ] || log "failed (exit $rc); removed $WORK"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

t_boot=$(date +%s.%N)
keyring_opt=()
[ -r "$KEYRING" ] && keyring_opt=(--keyring="$KEYRING")
if ! debootstrap --variant=minbase --components=main --include="$PACKAGES" \
        "${keyring_opt[@]}" "$SUITE" "$ROOTFS" "$MIRROR" >"$WORK/debootstrap.log" 2>&1; then
    tail -n 40 "$WORK/debootstrap.log" >&2
    [ -f "$ROOTFS/debootstrap/debootstrap.log" ] && tail -n 40 "$ROOTFS/debootstrap/debootstrap.log" >&2
    die "debootstrap failed"
fi
log "debootstrap done in $(elapsed "$t_boot") s"

# --- configure & slim the rootfs -----------------------------------------------
# apt: the same mirrors and Release checks the machine uses.
rm -f "$ROOTFS/etc/apt/sources.list"
cat >"$ROOTFS/etc/apt/sources.list.d/debian.sources" <<EOF
Types: deb
URIs: $MIRROR
Suites: $SUITE $SUITE-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg

Types: deb
URIs: $SECURITY_MIRROR
Suites: $SUITE-security
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
if [ -n "$APT_CONF" ]; then
    printf '%s\n' "$APT_CONF" >"$ROOTFS/etc/apt/apt.conf.d/99teleop-mirror"
fi
cat >"$ROOTFS/etc/apt/apt.conf.d/99teleop-slim" <<'EOF'
APT::Install-Recommends "false";
APT::Install-Suggests "false";
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
EOF
# dpkg: keep docs/man pages/translations out of later installs too.
cat >"$ROOTFS/etc/dpkg/dpkg.cfg.d/99teleop-nodoc" <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
path-include /usr/share/locale/locale.alias
path-exclude /usr/share/lintian/*
EOF

# CA: the machine's bundle as the system trust store, plus its extra CAs where
# update-ca-certificates will find them again if a derived image runs it.
install -m 0644 "$CA_BUNDLE" "$ROOTFS/etc/ssl/certs/ca-certificates.crt"
mkdir -p "$ROOTFS$EXTRA_CA_DIR"
for f in "${extra_cas[@]}"; do install -m 0644 "$f" "$ROOTFS$EXTRA_CA_DIR/"; done

# slim: apt caches and lists, docs, logs, host files debootstrap copied in.
rm -rf "$ROOTFS"/var/cache/apt/archives/*.deb "$ROOTFS"/var/cache/apt/*.bin \
    "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/var/cache/debconf/*-old \
    "$ROOTFS"/var/lib/dpkg/*-old "$ROOTFS"/usr/share/man/* "$ROOTFS"/usr/share/info/* \
    "$ROOTFS"/usr/share/lintian/* "$ROOTFS"/debootstrap
find "$ROOTFS/usr/share/doc" -mindepth 1 ! -type d ! -name copyright -delete
find "$ROOTFS/usr/share/doc" -mindepth 1 -type d -empty -delete
find "$ROOTFS/usr/share/locale" -mindepth 1 -maxdepth 1 ! -name locale.alias -exec rm -rf {} +
find "$ROOTFS/var/log" -type f -delete
: >"$ROOTFS/etc/resolv.conf"
rm -f "$ROOTFS/etc/hostname"
printf '127.0.0.1\tlocalhost\n::1\tlocalhost ip6-localhost ip6-loopback\n' >"$ROOTFS/etc/hosts"
: >"$ROOTFS/etc/machine-id"

# --- import ----------------------------------------------------------------------
t_imp=$(date +%s.%N)
tar --numeric-owner --xattrs -C "$ROOTFS" -cf - . |
    docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
        --change "LABEL org.opencontainers.image.title=teleop-base teleop.base.recipe=$HASH teleop.base.suite=$SUITE" \
        --change 'CMD ["/bin/bash"]' \
        --message "teleop base: debootstrap $SUITE minbase + $PACKAGES" \
        - "$IMAGE" >/dev/null
docker tag "$IMAGE" "$REPO:latest"
log "imported $IMAGE (tagged $REPO:latest) in $(elapsed "$t_imp") s;" \
    "size $(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{ printf "%.0f MB", $1 / 1e6 }')"
log "total $(elapsed "$t_start") s"
printf '%s\n' "$IMAGE"
