#!/usr/bin/env bash
# The README's test command as on a CPU without AMX that is SLOWDOWN times slower (default
# 2.8, the 2.0 GHz Xeon's ratio to the Xeon with AMX): /proc/cpuinfo without the amx,
# avx512_bf16 and vnni flags (so precision "auto" chooses fp32), oneDNN kept to
# AVX512_CORE, and a CPU quota of (cores / SLOWDOWN) for the whole run. Needs root (a
# cgroup v1 cpu controller and a private mount namespace). studies/suite_time/README.md, issue 18.
# Usage: studies/suite_time/suite_as_on_a_slower_cpu.sh [pytest arguments...]
set -euo pipefail
cd "$(dirname "$0")/../.."
slowdown="${SLOWDOWN:-2.8}"
group=/sys/fs/cgroup/cpu/sepn_drake_slow
mkdir -p "$group"
period=$(cat "$group/cpu.cfs_period_us")
quota=$(python3 -c "import os; print(int(os.cpu_count() * $period / $slowdown))")
echo "$quota" > "$group/cpu.cfs_quota_us"
echo $$ > "$group/cgroup.procs"
flags="$(mktemp)"
trap 'rm -f "$flags"' EXIT
sed -E 's/ (amx_[a-z0-9]+|avx512_bf16|avx512_vnni|avx_vnni|avx512_fp16)//g' /proc/cpuinfo > "$flags"
export ONEDNN_MAX_CPU_ISA=AVX512_CORE
unshare -m bash -c "mount --bind '$flags' /proc/cpuinfo && python -m pytest $*"
