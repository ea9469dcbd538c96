#!/usr/bin/env bash
# Debian packages the test suite needs: Xvfb and a software Vulkan driver (Mesa lavapipe) so a
# real Rerun viewer can render a screenshot of a recorded log headless, Chromium, which opens the
# --rerun-serve web viewer headless (tests/test_rerun_web.py), EGL with Mesa's drivers for
# MuJoCo's offscreen renderer (MUJOCO_GL=egl: scripts/render_readme_picture.py, the Gymnasium
# env's rgb_array) and OSMesa for MUJOCO_GL=osmesa (tests/test_gym_rl.py renders with both).
# With the argument `firmware` (make firmware): the C compiler, the Arm cross toolchain with
# newlib and QEMU that build and run the firmware (firmware/). Installs only what is missing;
# silent when all are present.
set -euo pipefail
if [ "${1:-}" = firmware ]; then
  packages=(gcc make gcc-arm-none-eabi libnewlib-arm-none-eabi binutils-arm-none-eabi qemu-system-arm)
else
  packages=(xvfb xauth mesa-vulkan-drivers libvulkan1 libxkbcommon-x11-0 libxcursor1 libxrandr2 libxi6 libx11-xcb1 chromium
            libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6)
fi
missing=()
for p in "${packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}"
fi
