#!/usr/bin/env bash
# Runs vknerf-bench's suites on the selected device (VKNERF_DEVICE) and writes
# their JSON and tables under out/bench/: the roofline, then the kernels twice,
# first with Mesa's shader cache disabled (cold first-dispatch compiles), then
# with it (warm). BENCHMARKS.md records what this printed.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --bin vknerf-bench
out=out/bench
mkdir -p "$out"
bench=./target/release/vknerf-bench
echo "== $(date -u +%Y-%m-%dT%H:%M:%SZ) $(uname -srm), $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg)"
$bench roofline --json "$out/roofline.json" | tee "$out/roofline.txt"
MESA_SHADER_CACHE_DISABLE=true $bench kernels --repeats "${REPEATS:-10}" --json "$out/kernels-cold.json" --markdown | tee "$out/kernels-cold.txt"
$bench kernels --repeats "${REPEATS:-10}" --json "$out/kernels-warm.json" --markdown | tee "$out/kernels-warm.txt"
echo "== done, load $(cut -d' ' -f1-3 /proc/loadavg)"
