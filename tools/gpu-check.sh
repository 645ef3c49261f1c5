#!/usr/bin/env bash
# vknerf on a machine with a Vulkan GPU, end to end: builds, runs the test
# suite with validation on the GPU, `vknerf-bench kernels`, a 5-minute lego
# training at 800x800, `vknerf-bench render` of its checkpoint at 800x800 and
# `vknerf-bench train` (the step against the device's ceilings), each stage's
# wall time and exit status recorded; a failing stage is reported and the
# next one runs. Writes OUT/gpu-check.json (the stages, the machine, and the
# suites' own JSON where jq is installed) and OUT/gpu-check.md (a summary
# with the suites' tables).
#
#   tools/gpu-check.sh [--data DIR] [--out DIR] [--device SEL] [--quick] [--allow-cpu]
#
# --data DIR    datasets folder holding nerf_synthetic/lego (default ../shared/data,
#               relative to the checkout)
# --out DIR     where everything goes (default out/gpu-check-<UTC date>)
# --device SEL  device index or name substring, as VKNERF_DEVICE (default:
#               VKNERF_DEVICE, else the first GPU `vknerf devices` lists)
# --quick       a short pass to check the script itself: one test binary, filtered,
#               the adam kernels only, 20 s of training, 200x200 renders, two
#               bench steps; runs on a CPU device (lavapipe) when there is no GPU
# --allow-cpu   run the full check on a CPU device when no GPU is found
#
# Exit status: 0 when every stage passed, 1 when any failed, 2 on bad usage
# or when no GPU is found (without --allow-cpu or --quick).
set -euo pipefail
cd "$(dirname "$0")/.."

data=../shared/data
out=""
device="${VKNERF_DEVICE:-}"
quick=0
allow_cpu=0
while (($#)); do
  case "$1" in
    --data) data="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --device) device="$2"; shift 2 ;;
    --quick) quick=1; allow_cpu=1; shift ;;
    --allow-cpu) allow_cpu=1; shift ;;
    -h|--help) sed -n '2,25p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "gpu-check: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
out="${out:-out/gpu-check-$(date -u +%Y%m%dT%H%M%SZ)}"
mkdir -p "$out/logs"
lego="$data/nerf_synthetic/lego"

# The sizes of a full check and of --quick.
if ((quick)); then
  train_seconds=20 train_downscale=4 eval_every=50
  render_args=(--sizes 200 --warmup 0 --repeats 1)
  kernels_args=(--filter adam --repeats 2 --warmup 1)
  bench_args=(--steps 2 --warmup 1 --repeats 1 --check-rays 32)
  tests=(--test suite bench::the_step_model)
  test_binaries=(--test suite)
else
  train_seconds=300 train_downscale=1 eval_every=5
  render_args=(--sizes 800)
  kernels_args=(--repeats 10)
  bench_args=(--steps 20 --warmup 5)
  tests=()
  test_binaries=()
fi

# One JSON string (escapes backslashes, quotes and control characters).
json_str() {
  local s=$1
  s=${s//\\/\\\\}
  s=${s//\"/\\\"}
  s=${s//$'\n'/\\n}
  s=${s//$'\t'/\\t}
  s=${s//$'\r'/}
  printf '"%s"' "$s"
}

names=() statuses=() seconds=() commands=() notes=()
failed=0

# stage NAME LIMIT_SECONDS CMD...: runs CMD (its output to logs/NAME.log and
# the terminal), records its wall time and exit status (124: past its limit),
# and never stops the script.
stage() {
  local name=$1 limit=$2
  shift 2
  local log="$out/logs/$name.log" start end rc
  echo "== gpu-check: $name: $*" | tee "$log"
  start=$(date +%s.%N)
  set +e
  timeout -k 30 "$limit" "$@" 2>&1 | tee -a "$log"
  rc=${PIPESTATUS[0]}
  set -e
  end=$(date +%s.%N)
  names+=("$name")
  statuses+=("$rc")
  seconds+=("$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.1f", b - a }')")
  commands+=("$*")
  notes+=("")
  if ((rc != 0)); then
    failed=1
    echo "== gpu-check: $name FAILED (exit status $rc)" | tee -a "$log"
  fi
}

# skip NAME WHY: records a stage that could not run.
skip() {
  names+=("$1") statuses+=("skipped") seconds+=("0") commands+=("") notes+=("$2")
  failed=1
  echo "== gpu-check: $1 skipped: $2"
}

stage build 3600 cargo build --release --bins
stage build-tests 3600 cargo test --release --no-run "${test_binaries[@]}"

vknerf=./target/release/vknerf
bench=./target/release/vknerf-bench
devices=$("$vknerf" devices 2>&1 || true)
printf '%s\n' "$devices" >"$out/devices.txt"
# Why the device stages cannot run (empty: they can).
no_run="" no_gpu=0
if [[ ! -x "$vknerf" || ! -x "$bench" ]]; then
  no_run="the build left no binaries"
else
  # The first GPU listed (the list is best first: discrete, integrated,
  # virtual), else with --allow-cpu the first device.
  [[ -n "$device" ]] || device=$(printf '%s\n' "$devices" | sed -n 's/^device #\([0-9]*\): .*(\(discrete\|integrated\|virtual\) GPU)$/\1/p' | head -n 1)
  ((!allow_cpu)) || [[ -n "$device" ]] || device=$(printf '%s\n' "$devices" | sed -n 's/^device #\([0-9]*\): .*/\1/p' | head -n 1)
  if [[ -z "$device" ]]; then
    no_gpu=1
    no_run="no Vulkan GPU found (see devices.txt); name one with --device, or pass --allow-cpu"
  fi
fi
chosen="none"
on_cpu=0
if [[ -z "$no_run" ]]; then
  export VKNERF_DEVICE="$device"
  chosen=$(printf '%s\n' "$devices" | grep -m1 "^device #$device:" || echo "VKNERF_DEVICE=$device")
  [[ "$chosen" != *"(CPU)" ]] || on_cpu=1
  echo "== gpu-check: device $chosen"
  # The suite under validation (the tests open their contexts with it; the
  # binaries they start read VKNERF_VALIDATION).
  stage tests 7200 env VKNERF_VALIDATION=1 cargo test --release "${tests[@]}"
  stage kernels 3600 "$bench" kernels "${kernels_args[@]}" --markdown --json "$out/kernels.json"
  if [[ -d "$lego" ]]; then
    stage train 1800 "$vknerf" train --data "$lego" --downscale "$train_downscale" \
      --seconds "$train_seconds" --eval-every "$eval_every" --out "$out/lego"
    if [[ -f "$out/lego/checkpoint.safetensors" ]]; then
      stage render 1800 "$bench" render --checkpoint "$out/lego/checkpoint.safetensors" \
        --data "$lego" --downscale "$train_downscale" "${render_args[@]}" --json "$out/render.json"
    else
      skip render "no checkpoint from the train stage"
    fi
    stage train-step 1800 "$bench" train --data "$lego" --downscale 4 "${bench_args[@]}" \
      --markdown --json "$out/train-step.json"
  else
    for s in train render train-step; do skip "$s" "no lego dataset at $lego"; done
  fi
else
  echo "gpu-check: $no_run" >&2
  for s in tests kernels train render train-step; do skip "$s" "$no_run"; done
fi

# The JSON: the stages, the machine, and each suite's own JSON (with jq).
commit=$(git rev-parse HEAD 2>/dev/null || echo unknown)
dirty=false
[[ -n "$(git status --porcelain --untracked-files=no 2>/dev/null || true)" ]] && dirty=true
gpu_line=$(nvidia-smi -L 2>/dev/null | head -n 1 || true)
{
  printf '{\n  "suite": "gpu-check",\n  "date": %s,\n' "$(json_str "$(date -u +%Y-%m-%dT%H:%M:%SZ)")"
  printf '  "git_commit": %s,\n  "git_dirty": %s,\n' "$(json_str "$commit")" "$dirty"
  printf '  "quick": %s,\n  "on_cpu": %s,\n' "$( ((quick)) && echo true || echo false)" "$( ((on_cpu)) && echo true || echo false)"
  printf '  "device": %s,\n  "devices": %s,\n' "$(json_str "$chosen")" "$(json_str "$devices")"
  printf '  "machine": %s,\n  "nvidia_smi": %s,\n' "$(json_str "$(uname -srm), $(nproc) cores")" "$(json_str "$gpu_line")"
  printf '  "data": %s,\n  "passed": %s,\n  "stages": [\n' "$(json_str "$data")" "$( ((failed)) && echo false || echo true)"
  for i in "${!names[@]}"; do
    status=${statuses[$i]}
    [[ "$status" =~ ^[0-9]+$ ]] || status=$(json_str "$status")
    printf '    {"name": %s, "exit_status": %s, "seconds": %s, "command": %s, "note": %s, "log": %s}%s\n' \
      "$(json_str "${names[$i]}")" "$status" "${seconds[$i]}" "$(json_str "${commands[$i]}")" \
      "$(json_str "${notes[$i]}")" "$(json_str "logs/${names[$i]}.log")" \
      "$( ((i + 1 < ${#names[@]})) && echo , || true)"
  done
  printf '  ]\n}\n'
} >"$out/gpu-check.stages.json"
if command -v jq >/dev/null; then
  args=()
  for f in kernels render train-step; do
    if [[ -f "$out/$f.json" ]]; then args+=(--slurpfile "${f//-/_}" "$out/$f.json"); else args+=(--argjson "${f//-/_}" '[]'); fi
  done
  if [[ -f "$out/lego/metrics.json" ]]; then args+=(--slurpfile train "$out/lego/metrics.json"); else args+=(--argjson train '[]'); fi
  if jq "${args[@]}" '. + {kernels: $kernels[0], train: $train[0], render: $render[0], train_step: $train_step[0]}' \
    "$out/gpu-check.stages.json" >"$out/gpu-check.json"; then
    rm "$out/gpu-check.stages.json"
  else
    echo "== gpu-check: jq could not merge the suites' JSON; gpu-check.json holds the stages only"
    mv "$out/gpu-check.stages.json" "$out/gpu-check.json"
  fi
else
  mv "$out/gpu-check.stages.json" "$out/gpu-check.json"
fi

# The summary: the stages, then each suite's own table from its log.
{
  echo "# vknerf GPU check"
  echo
  echo "$(date -u +%Y-%m-%dT%H:%M:%SZ), commit \`$commit\`$( [[ $dirty == true ]] && echo ' (working tree modified)'), $(uname -srm), $(nproc) cores"
  echo
  echo "Device: \`$chosen\`${gpu_line:+ ($gpu_line)}$( ((on_cpu)) && echo ' -- a CPU device, not a GPU')"
  if ((quick)); then
    echo
    echo "**Quick mode** (--quick): one test binary, filtered; the adam kernels; 20 s of training at 200x200; one 200x200 render; two bench steps."
  fi
  echo
  echo "| stage | status | seconds | command |"
  echo "|---|---|---:|---|"
  for i in "${!names[@]}"; do
    s=${statuses[$i]}
    case "$s" in 0) s=pass ;; skipped) s="skipped: ${notes[$i]}" ;; 124|137) s="**timed out** ($s)" ;; *) s="**FAILED** ($s)" ;; esac
    echo "| ${names[$i]} | $s | ${seconds[$i]} | \`${commands[$i]}\` |"
  done
  section() {
    local title=$1 log="$out/logs/$2.log" filter=$3
    [[ -f "$log" ]] || return 0
    echo
    echo "## $title"
    echo
    eval "$filter" <"$log" || true
  }
  section "Tests" tests "grep -E '^test result:|FAILED|panicked' | head -n 60 | sed 's/^/    /'"
  section "Kernels (vknerf-bench kernels --markdown)" kernels "grep '^|'"
  section "Lego training" train "grep -avE '^\[|compiling' | tail -n 15 | sed 's/^/    /'"
  section "Render" render "sed -n '/render path/,\$p' | sed 's/^/    /'"
  section "The step against the machine (vknerf-bench train --markdown)" train-step "grep '^|'"
} >"$out/gpu-check.md"

echo "== gpu-check: wrote $out/gpu-check.json and $out/gpu-check.md"
if ((no_gpu)); then
  exit 2
elif ((failed)); then
  echo "== gpu-check: some stages failed or were skipped (see the summary)"
  exit 1
fi
