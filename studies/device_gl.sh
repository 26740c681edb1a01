#!/bin/bash
# Source at the start of a device call that renders with MuJoCo: unpacks the carried EGL loader
# debs (.gl, `bench/device_prep.sh`) into /, points GLVND at NVIDIA's EGL vendor file where the
# machine has one, then sources device_env.sh (the carried wheels) and sets MUJOCO_GL=egl.
for f in .gl/*.deb; do dpkg -x "$f" /; done
ldconfig
E=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
[ -f $E ] && export __EGL_VENDOR_LIBRARY_FILENAMES=$E
source "$(dirname "${BASH_SOURCE[0]}")/device_env.sh"
export MUJOCO_GL=egl
