#!/usr/bin/env bash
# figures.sh OUTDIR - the paper's figures: btfigures writes the CSVs (and the
# images that are pictures), gnuplot draws the plots from them.
# BT_BIN: where btfigures is (default bin/).
set -eu
out=${1:-figures}
bin=${BT_BIN:-bin}
command -v gnuplot >/dev/null || { echo "figures: gnuplot is missing (scripts/deps.sh installs gnuplot-nox)" >&2; exit 1; }
mkdir -p "$out"
start=$(date +%s)
"$bin/btfigures" "$out"
here=$(cd "$(dirname "$0")" && pwd)
(cd "$out" && gnuplot "$here/figures.gp")
echo "figures: wrote $(ls "$out"/*.png | wc -l) PNGs with their CSVs in $out/ ($(( $(date +%s) - start )) s)"
