# syntax=docker/dockerfile:1
#
# backtrace: btserver, and a btclient for the health check, on Debian bookworm.
#
#   docker build -f docker/Dockerfile -t backtrace/btserver .      (from the repository root)
#   docker run --rm -p 7878:7878 backtrace/btserver
#   make docker-test       builds it and checks it (scripts/docker-test.sh)
#
# The runtime stage is debian:bookworm-slim plus the two binaries and the
# Debian packages of the shared libraries they link (libmodbus, libmicrohttpd,
# libturbojpeg, libpng): a few MB.
# The btclient here is bin/btclient-noimage, the client built without
# OpenImageIO (which alone would add some 900 MB): it pings, reads stats and
# gets or sets the scene, and writes no image.  Render images with a btclient
# outside the container (--host).
#
# ARCH is passed to the Makefile.  The default (empty) builds for any x86-64 or
# arm64 host; the Makefile's own default, -march=native, would tie the image
# to the CPU that built it.  Frames are bit-identical between processes built
# with the same ARCH: all replicas of one image agree, and so does a btclient
# built with `make ARCH=` (make docker-test checks it).  Build with
# --build-arg ARCH=-march=native only if the image runs on the machine (or
# CPU family) that builds it.

ARG DEBIAN=bookworm

FROM debian:${DEBIAN} AS build
ARG ARCH=
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        build-essential pkg-config libmodbus-dev \
        libmicrohttpd-dev libturbojpeg0-dev libpng-dev \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
# Only what the two programs are made of: no build/ or bin/ left over from
# the host.
COPY Makefile ./
COPY worker/ worker/
COPY proto/ proto/
COPY client/ client/
COPY server/ server/
RUN make -j"$(nproc)" ARCH="${ARCH}" BUILD=/tmp/build BIN=/tmp/bin \
        /tmp/bin/btserver /tmp/bin/btclient-noimage \
 && mkdir -p /staging/usr/local/bin \
 && cp /tmp/bin/btserver /staging/usr/local/bin/btserver \
 && cp /tmp/bin/btclient-noimage /staging/usr/local/bin/btclient \
 && strip /staging/usr/local/bin/btserver /staging/usr/local/bin/btclient \
 && /staging/usr/local/bin/btclient --version
# The Debian packages that own the libraries the binaries link directly
# (apt brings the rest): the runtime stage installs exactly these.
RUN set -e; cd /staging/usr/local/bin; \
    for b in btserver btclient; do \
        ldd "$b" | awk '$2 == "=>" && $3 ~ /^\// {print $1, $3}' > /tmp/ldd; \
        objdump -p "$b" | awk '$1 == "NEEDED" {print $2}' | while read -r so; do \
            awk -v so="$so" '$1 == so {print $2}' /tmp/ldd; \
        done; \
    done | sort -u | while read -r lib; do \
        dpkg -S "$lib" 2>/dev/null || dpkg -S "$(readlink -f "$lib")"; \
    done | cut -d: -f1 | sort -u > /staging/runtime-packages; \
    cat /staging/runtime-packages

FROM debian:${DEBIAN}-slim AS runtime
COPY --from=build /staging/runtime-packages /tmp/runtime-packages
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive xargs -a /tmp/runtime-packages \
        apt-get install -y --no-install-recommends \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /var/cache/apt/archives/*.deb \
        /var/log/apt /var/log/dpkg.log /tmp/runtime-packages \
 && useradd --system --uid 10001 --user-group --no-create-home --home-dir /nonexistent \
        --shell /usr/sbin/nologin backtrace
COPY --from=build /staging/usr/local/bin/btserver /staging/usr/local/bin/btclient /usr/local/bin/

# Numeric, so an orchestrator can check runAsNonRoot without /etc/passwd.
USER 10001:10001
# 7878: the binary protocol (proto/PROTOCOL.md); 1502: Modbus TCP (proto/MODBUS.md);
# 7880: HTTP (server/HTTP.md: live view, /metrics, and /healthz, which an
# orchestrator's HTTP probe can ask; the check below needs no HTTP client).
EXPOSE 7878/tcp 1502/tcp 7880/tcp
# btserver finishes the frame in flight on SIGTERM (10 s at most): give it
# that long before the SIGKILL (docker stop -t 15, compose stop_grace_period).
STOPSIGNAL SIGTERM
# The check asks the port btserver itself reports: the ENTRYPOINT below makes
# it write its port file, whatever --port a CMD gives (and wherever it is
# published).  It needs only libc: the btclient here has no image writer.
HEALTHCHECK --interval=10s --timeout=5s --start-period=5s --retries=3 \
    CMD ["/bin/sh", "-c", "port=$(sed -n 's/^proto=//p' /tmp/btserver.port) && exec btclient --host \"127.0.0.1:${port:?no port file}\" --timeout 3000 --quiet ping"]
ENTRYPOINT ["btserver", "--port-file", "/tmp/btserver.port"]
# 0.0.0.0 inside the container only: from outside, only the published ports
# reach it.  Modbus has no authentication, and containers on the same network
# reach it too: docker/compose.yaml turns it off (--no-modbus) on the replicas.
CMD ["--bind", "0.0.0.0", "--port", "7878", "--modbus-bind", "0.0.0.0", "--modbus-port", "1502", \
     "--http-bind", "0.0.0.0", "--http-port", "7880"]
