#!/usr/bin/env bash
# Installs what vknerf's build and tests need on Debian/Ubuntu, when missing:
# the Vulkan loader and headers, Mesa's lavapipe (a CPU Vulkan driver), the
# Khronos validation layers, Debian's shaderc/glslang/SPIRV-Tools libraries
# (linked statically by build.rs; no from-source shaderc build, no cmake), and
# ffmpeg (orbit videos: vknerf runs the program, it does not link it) and
# Chromium (the viewer's browser test runs it headless).
# Safe to rerun: it installs only what is missing and says what it installs.
set -euo pipefail

packages=(
  libvulkan1 libvulkan-dev       # Vulkan loader and headers
  mesa-vulkan-drivers            # lavapipe, the CPU Vulkan driver
  vulkan-validationlayers        # VK_LAYER_KHRONOS_validation (tests run with it)
  libshaderc-dev glslang-dev spirv-tools  # GLSL -> SPIR-V at build time
  vulkan-tools                   # vulkaninfo, for debugging
  fonts-dejavu-core              # the font of vknerf-bench quality's charts (read at run time)
  ffmpeg                         # orbit videos as MP4 / WebM (render --video; the video tests)
  chromium                       # headless browser of the viewer's test (tests/suite/viewer.rs)
  pkg-config g++                 # shaderc-sys probes with pkg-config; links libstdc++
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if ((${#missing[@]})); then
  echo "tools/setup.sh: installing ${missing[*]}"
  sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    sudo="sudo"
  fi
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update -qq
  $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "tools/setup.sh: all packages present (${packages[*]})"
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "tools/setup.sh: cargo not found; install Rust (https://rustup.rs) and rerun" >&2
  exit 1
fi

# vulkaninfo and some drivers want a runtime folder.
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
  echo "tools/setup.sh: note: XDG_RUNTIME_DIR is unset; vulkaninfo may complain (vknerf does not need it)"
fi
