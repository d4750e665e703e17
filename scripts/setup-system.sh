#!/usr/bin/env bash
# System libraries difftrans needs beyond PyPI:
#   - an LLVM >= 17 shared library for Mitsuba's fast CPU variant (llvm_ad_rgb);
#     Debian 12's default LLVM 14/15 crash with "Cannot select: fminimum".
#   - glslangValidator (shader export checks) and Mesa EGL (headless OpenGL for moderngl).
# Installs what is missing when run as root on Debian/Ubuntu; otherwise prints what to install.
set -euo pipefail

have_llvm() {
  if [ -n "${DRJIT_LIBLLVM_PATH:-}" ] && [ -f "$DRJIT_LIBLLVM_PATH" ]; then return 0; fi
  for v in 25 24 23 22 21 20 19 18 17; do
    for f in /usr/lib/x86_64-linux-gnu/libLLVM-$v.so /usr/lib/aarch64-linux-gnu/libLLVM-$v.so \
             /usr/lib/llvm-$v/lib/libLLVM.so /usr/lib/llvm-$v/lib/libLLVM-$v.so \
             /usr/lib/x86_64-linux-gnu/libLLVM.so.$v.1 /usr/lib/x86_64-linux-gnu/libLLVM-$v.so.1; do
      [ -f "$f" ] && return 0
    done
  done
  return 1
}
have_egl() { ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so'; }
have_glslang() { command -v glslangValidator >/dev/null 2>&1; }

missing=()
have_llvm || missing+=(libllvm19)
have_glslang || missing+=(glslang-tools)
have_egl || missing+=(libegl1 libegl-mesa0 libgl1-mesa-dri)

if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi

if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "difftrans setup: installing system packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y --no-install-recommends "${missing[@]}" >/dev/null 2>&1 || {
    apt-get update -qq >/dev/null 2>&1 || true
    apt-get install -y --no-install-recommends "${missing[@]}"
  }
  exit 0
fi

echo "difftrans setup: missing system packages: ${missing[*]}" >&2
echo "  On Debian/Ubuntu run:  sudo apt-get install ${missing[*]}" >&2
echo "  libllvm19 (any LLVM >= 17 shared library) is needed by Mitsuba's llvm_ad_rgb variant;" >&2
echo "  or point DRJIT_LIBLLVM_PATH at an existing libLLVM-17+.so." >&2
exit 1
