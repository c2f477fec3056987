#!/bin/bash
# The README's "Measured figures", re-measured in one go (≈ 3 min on the 2-core machine, which
# should be otherwise idle). Usage, from the repository root, after `pip install '.[all,bench]'`:
#     bash scripts/measure.sh [PYTHON] [RECORDING.mcap]
# PYTHON defaults to `python`; RECORDING (for `k2pi process`) defaults to the one `k2pi demo
# --seed 1 --record` writes into measure-out/demo/run.mcap, made on first use.
# Criterion benches: thread CPU time (the sliding window also prints a per-phase wall-time
# line), 10 samples each (the
# /proc thread clock advances in 4 ms ticks: short samples would read zero). Peer scripts:
# thread CPU time, the peers in the same run.
set -euo pipefail
PY="${1:-python}"
K2PI="$(dirname "$(command -v "$PY")")/k2pi"
OUT=measure-out
mkdir -p "$OUT"
REC="${2:-$OUT/demo/run.mcap}"
[ -f "$REC" ] || "$K2PI" demo --seed 1 --record --out "$OUT/demo" > /dev/null
exec 3>&1  # the command lines go to the terminal even where a command's output is filtered
run() { echo >&3; echo "\$ $*   # $(uptime | sed 's/.*load/load/')" >&3; "$@"; }
git log --oneline -1
# The SIMD level the kernels run at (crates/k2pi-core/src/simd.rs; K2PI_SIMD caps it).
"$PY" -c "import k2pi; print('simd level', k2pi.simd_level(), 'of', k2pi.simd_detected())"
run cargo bench -q -p k2pi-core --bench slam_step -- --warm-up-time 1 --measurement-time 3 2>&1 | grep -E "^slam_step|time:"
run cargo bench -q -p k2pi-core --bench imaging -- --warm-up-time 1 --measurement-time 3 --sample-size 10 \
    'integrate/(10|sliding_scan|sliding_recentre)|image_stage/(scan_image|integrate_3_scans_highpass/)|polar2cart/(W=|oxford)' 2>&1 | grep -E "^[a-z_0-9]+/|time:"
run cargo bench -q -p k2pi-core --bench slam -- --warm-up-time 1 --measurement-time 3 --sample-size 10 \
    'ekf_step/k=300|phasecorr/W=1024|rotsearch_fourier_mellin/W=1024' 2>&1 | grep -E "^slam/|time:"
for i in 1 2; do run "$PY" benches/peers/phasecorr.py --sizes 1024 --clock cpu 2>&1 | tail -8; done
run "$PY" benches/peers/ekf.py --ks 300 2>&1 | tail -7
run "$PY" benches/peers/rotsearch.py --sizes 1024 --clock cpu 2>&1 | tail -9
run "$PY" benches/peers/polar2cart.py --clock cpu 2>&1 | tail -10
rm -rf "$OUT/process"
run /usr/bin/time -f "%e s wall, %U s user CPU" taskset -c 0 "$K2PI" process "$REC" --out "$OUT/process" --quiet
