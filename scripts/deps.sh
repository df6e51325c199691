#!/usr/bin/env bash
# deps.sh - install the Debian packages backtrace needs to build, test and
# benchmark.  As root it runs apt-get; otherwise it prints the command to run.
# Fuzzing (make fuzz): clang pulls clang-14, and libclang-rt-14-dev holds
# libclang_rt.fuzzer-x86_64.a, which -fsanitize=fuzzer links (libfuzzer-14-dev,
# the standalone libFuzzer.a, is not needed).  python3-serial-asyncio: pymodbus
# 3.0 imports it, and it is only a Recommends.  The HTTP door: libmicrohttpd,
# TurboJPEG and libpng; its tests: promtool (prometheus) checks /metrics,
# chromium-headless-shell loads the page.
set -eu
PKGS="build-essential pkg-config libopenimageio-dev openimageio-tools libmodbus-dev
libcriterion-dev povray mbpoll python3 python3-pymodbus python3-serial-asyncio haproxy gnuplot-nox
clang libclang-rt-14-dev valgrind procps
libmicrohttpd-dev libturbojpeg0-dev libpng-dev prometheus chromium-headless-shell"
missing=""
for p in $PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -z "$missing" ]; then
    echo "deps: all packages present"
    exit 0
fi
if [ "$(id -u)" -eq 0 ]; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update
    apt-get install -y --no-install-recommends $missing
else
    echo "deps: missing packages:$missing" >&2
    echo "run:  sudo apt-get update && sudo apt-get install -y$missing" >&2
    exit 1
fi
