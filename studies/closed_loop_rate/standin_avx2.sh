#!/usr/bin/env bash
# Issue 29's rows on an AVX2-only stand-in at this CPU's clock: the AVX-512 and AMX flags
# hidden from /proc/cpuinfo (so `auto` picks fp32), oneDNN and ATen held to AVX2, llvmpipe
# to 256-bit vectors. It shows what the instruction set alone costs, not a slower clock or
# smaller caches. Needs root (a private mount namespace); run from anywhere:
#     bash studies/closed_loop_rate/standin_avx2.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
flags="$(mktemp)"
trap 'rm -f "$flags"' EXIT
sed -E 's/ (amx_[a-z0-9]+|avx512[a-z0-9_]*|avx_vnni)//g' /proc/cpuinfo > "$flags"
export ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2 LP_NATIVE_VECTOR_WIDTH=256
rows="render_fps_240x320 control_hz_sepn_60x80 control_hz_mpc_sepn_60x80 servo_resize_ms_240x320_to_60x80"
for part in simulate render resize encoder controller total; do
    for model in 60x80 120x160; do rows="$rows loop_ms_${part}_240x320_to_$model"; done
done
rows="$rows loop_hz_240x320_to_60x80 loop_hz_240x320_to_120x160"
unshare -m bash -c "mount --bind '$flags' /proc/cpuinfo && python scripts/benchmark.py \
    --only $rows --json studies/closed_loop_rate/results/standin_avx2.json"
