#!/usr/bin/env bash
# Ensure the Debian libraries the stack links against are present (open3d: libusb; bpy: X11/GL/EGL stubs
# and Mesa for Workbench) and Chromium (tests/test_report_browser.py loads the HTML report in it headless).
# Installs them when missing and running as root, else names them and fails (only warns when Chromium alone
# is missing: its test skips without it).
set -euo pipefail
declare -A lib_pkg=(
  [libusb-1.0.so.0]=libusb-1.0-0
  [libX11.so.6]=libx11-6 [libXrender.so.1]=libxrender1 [libXfixes.so.3]=libxfixes3 [libXi.so.6]=libxi6
  [libxkbcommon.so.0]=libxkbcommon0 [libSM.so.6]=libsm6 [libXext.so.6]=libxext6 [libGL.so.1]=libgl1
  [libEGL.so.1]=libegl1 [libEGL_mesa.so.0]=libegl-mesa0 [libgbm.so.1]=libgbm1
)
missing=()
for lib in "${!lib_pkg[@]}"; do
  ldconfig -p | grep -q "$lib" || missing+=("${lib_pkg[$lib]}")
done
# Mesa's DRI drivers are not in the linker cache; look for the software rasterizer instead.
ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1 || missing+=(libgl1-mesa-dri)
optional=()
command -v chromium >/dev/null || optional+=(chromium)
[ $((${#missing[@]} + ${#optional[@]})) -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] && [ ${#missing[@]} -eq 0 ]; then
  echo "sysdeps: chromium is missing (the report's browser test skips): sudo apt-get install chromium" >&2
  exit 0
fi
missing+=("${optional[@]}")
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
  echo "sysdeps: installing ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "sysdeps: missing system packages: ${missing[*]}" >&2
  echo "sysdeps: install them with: sudo apt-get install ${missing[*]}" >&2
  exit 1
fi
