#!/usr/bin/env bash
# docker-test.sh - build the btserver image (docker/Dockerfile) and check it
# as an operator would meet it.  `make docker-test` runs it; `make test` does not.
#
#   1. a Docker daemon: the one running, else dockerd started here (and stopped
#      again at the end) when it is installed; without Docker the test is
#      skipped with a message and exits 0;
#   2. the base images debian:bookworm and debian:bookworm-slim: when neither
#      is present (no registry is needed), one minimal Debian made with
#      `debootstrap --variant=minbase bookworm` is imported under both names;
#   3. the image, built with the classic builder and host networking (its apt
#      reaches the Debian mirror the base's sources.list names) from a context
#      holding only the source folders;
#   4. a container on the host's network, bound to 127.0.0.1 and a free port,
#      and then: PING answered; a frame rendered by the container is byte for
#      byte the in-process render of a btclient built here with ARCH= (the
#      image's flags); the HTTP door answers /healthz, its /frame.png has the
#      same pixels and /metrics counts the frames; btserver runs as uid 10001,
#      not root; the health check,
#      which reads the port btserver reports, says "healthy"; and the image
#      adds at most BT_DOCKER_MAX_MB (40) MB over debian:bookworm-slim.
#
# Environment: BT_BIN (btclient to talk to the container, default bin/),
# BT_DOCKER_IMAGE (default backtrace/btserver:test), BT_DOCKER_MAX_MB.
# Only BT_DOCKER_STEP=base: stop after step 2.
set -eu
cd "$(dirname "$0")/.."
root=$(pwd)
work=$root/build/docker
image=${BT_DOCKER_IMAGE:-backtrace/btserver:test}
max_mb=${BT_DOCKER_MAX_MB:-40}
bin=${BT_BIN:-$root/bin}
mkdir -p "$work"

say() { echo "docker-test: $*"; }
skip() { say "SKIPPED: $*"; exit 0; }
die() { say "FAILED: $*"; exit 1; }

dockerd_pid=""
container=""
rootfs=""
cleanup() {
    [ -n "$rootfs" ] && rm -rf "$rootfs"
    [ -n "$container" ] && docker rm -f "$container" >/dev/null 2>&1 || true
    if [ -n "$dockerd_pid" ]; then
        say "stopping the dockerd started here (pid $dockerd_pid)"
        kill "$dockerd_pid" 2>/dev/null || true
        for _ in $(seq 1 50); do kill -0 "$dockerd_pid" 2>/dev/null || break; sleep 0.2; done
    fi
}
trap cleanup EXIT

# ---- 1. the daemon
command -v docker >/dev/null || skip "no docker command on this machine (Debian: apt-get install docker.io)"
if ! docker info >/dev/null 2>&1; then
    command -v dockerd >/dev/null ||
        skip "the Docker daemon is not running and dockerd is not installed (Debian: apt-get install docker.io)"
    [ "$(id -u)" -eq 0 ] || skip "the Docker daemon is not running, and starting dockerd needs root"
    say "starting dockerd (log: $work/dockerd.log)"
    dockerd >"$work/dockerd.log" 2>&1 &
    dockerd_pid=$!
    for _ in $(seq 1 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
    docker info >/dev/null 2>&1 || { tail -n 20 "$work/dockerd.log"; die "dockerd did not come up in 60 s"; }
fi
say "Docker $(docker version -f '{{.Server.Version}}' 2>/dev/null)"

# ---- 2. the base images
have() { docker image inspect "$1" >/dev/null 2>&1; }
if ! have debian:bookworm-slim && ! have debian:bookworm; then
    if ! command -v debootstrap >/dev/null; then
        [ "$(id -u)" -eq 0 ] || skip "no base image and no debootstrap to make one (apt-get install debootstrap)"
        say "installing debootstrap"
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends debootstrap >/dev/null
    fi
    # outside build/: the Makefile reads every *.d below it, and /etc/rc2.d is one
    rootfs=$(mktemp -d /var/tmp/bt-rootfs.XXXXXX)
    say "no base image: debootstrap --variant=minbase bookworm (a few minutes)"
    debootstrap --variant=minbase bookworm "$rootfs" >"$work/debootstrap.log" 2>&1 ||
        { tail -n 20 "$work/debootstrap.log"; die "debootstrap failed"; }
    # what the slim image leaves out as well: package lists, caches, docs
    rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/*.bin \
        "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/usr/share/doc/* \
        "$rootfs"/usr/share/man/* "$rootfs"/usr/share/locale/*
    tar -C "$rootfs" -c . | docker import - debian:bookworm-slim >/dev/null
    rm -rf "$rootfs"
    rootfs=""
fi
have debian:bookworm-slim || docker tag debian:bookworm debian:bookworm-slim
have debian:bookworm || docker tag debian:bookworm-slim debian:bookworm
base_bytes=$(docker image inspect -f '{{.Size}}' debian:bookworm-slim)
say "base debian:bookworm-slim: $((base_bytes / 1000000)) MB"
[ "${BT_DOCKER_STEP:-}" = base ] && exit 0

# ---- 3. the image
ctx=$work/context
rm -rf "$ctx" && mkdir -p "$ctx"
cp -r Makefile worker proto client server docs docker "$ctx"/
say "building $image"
t0=$SECONDS
DOCKER_BUILDKIT=0 docker build --network host -f "$ctx/docker/Dockerfile" -t "$image" "$ctx" \
    >"$work/build.log" 2>&1 || { tail -n 30 "$work/build.log"; die "docker build failed (log: $work/build.log)"; }
say "built in $((SECONDS - t0)) s"

# ---- 4. the container
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
port=$(free_port)
hport=$(free_port)
container=bt-docker-test-$$
docker run -d --name "$container" --network host "$image" \
    --bind 127.0.0.1 --port "$port" --no-modbus --http-bind 127.0.0.1 --http-port "$hport" >/dev/null
fail=0
check() { # name, then the command; prints one line
    local name=$1
    shift
    if "$@"; then say "ok   $name"; else say "FAIL $name"; fail=1; fi
}
up=0
for _ in $(seq 1 100); do
    "$bin/btclient" --host "127.0.0.1:$port" --timeout 2000 ping >/dev/null 2>&1 && { up=1; break; }
    sleep 0.2
done
[ $up -eq 1 ] || { docker logs "$container" 2>&1 | tail -n 20; die "btserver in the container never answered"; }

check "PING: $("$bin/btclient" --host "127.0.0.1:$port" ping 2>&1)" \
    "$bin/btclient" --host "127.0.0.1:$port" --quiet ping

# the in-process render of a build with the image's flags (ARCH= : no -march)
noarch=$root/build/noarch
say "building btclient with ARCH= in $noarch"
make -s ARCH= BUILD="$noarch" BIN="$noarch/bin" "$noarch/bin/btclient" >"$work/noarch.log" 2>&1 ||
    { tail -n 20 "$work/noarch.log"; die "the ARCH= build failed"; }
frame_same() {
    local tag=$1
    shift
    "$noarch/bin/btclient" "$@" -o "$work/$tag-local.ppm" &&
        "$bin/btclient" --host "127.0.0.1:$port" "$@" -o "$work/$tag-docker.ppm" &&
        cmp "$work/$tag-local.ppm" "$work/$tag-docker.ppm"
}
check "frame 640x360 (the default scene) byte-identical to the ARCH= in-process render" \
    frame_same default --size 640x360
check "frame of docs/chain.scene byte-identical to the ARCH= in-process render" \
    frame_same chain --scene docs/chain.scene --size 400x250

# the HTTP door (server/HTTP.md): /healthz while the workers are up, and a
# snapshot whose pixels are the ARCH= in-process render's
http_get() { python3 -c 'import sys, urllib.request
r = urllib.request.urlopen(sys.argv[1], timeout=20)
sys.stdout.buffer.write(r.read())' "$1"; }
check "HTTP /healthz: $(http_get "http://127.0.0.1:$hport/healthz" 2>&1 | head -c 60)" \
    http_get "http://127.0.0.1:$hport/healthz"
http_frame_same() {
    "$noarch/bin/btclient" --size 160x100 -o "$work/http-local.png" &&
        http_get "http://127.0.0.1:$hport/frame.png?size=160x100" >"$work/http-docker.png" &&
        idiff -fail 0 -warn 0 "$work/http-local.png" "$work/http-docker.png" >/dev/null
}
check "HTTP /frame.png?size=160x100 pixel for pixel the ARCH= in-process render" http_frame_same
check "HTTP /metrics counts the frames" \
    sh -c "python3 -c 'import sys, urllib.request; print(urllib.request.urlopen(sys.argv[1], timeout=20).read().decode())' \
        http://127.0.0.1:$hport/metrics | grep -q '^btserver_frames_total [1-9]'"

uid=$(docker exec "$container" id -u)
pid=$(docker inspect -f '{{.State.Pid}}' "$container")
host_uid=$(awk '$1 == "Uid:" {print $2}' "/proc/$pid/status")
check "non-root: uid $uid in the container, btserver's uid $host_uid" \
    test "$uid" = 10001 -a "$host_uid" = 10001

health=starting
for _ in $(seq 1 60); do
    health=$(docker inspect -f '{{.State.Health.Status}}' "$container")
    [ "$health" = starting ] || break
    sleep 1
done
check "health: $health (port $port, the check reads btserver's port file)" test "$health" = healthy

bytes=$(docker image inspect -f '{{.Size}}' "$image")
added=$(( (bytes - base_bytes) / 1000000 ))
check "size: $((bytes / 1000000)) MB, $added MB over debian:bookworm-slim (at most $max_mb)" \
    test $((bytes - base_bytes)) -le $((max_mb * 1000000))

[ $fail -eq 0 ] || { docker logs "$container" 2>&1 | tail -n 20; die "see above"; }
say "passed"
