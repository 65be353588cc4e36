#!/usr/bin/env bash
# On a GPU machine: prints the adapter and runs `swindepth bench` (the depth network's forward
# at 640x192 batch 1, the full training step at 640x192 batch 12 and its device memory) with
# the `gpu` (WGSL) and the `vulkan` (SPIR-V) builds, in about 10 minutes at most.
#
#   scripts/gpu_bench.sh [PACK [OUT]]
#
# PACK (default .gpu) is what scripts/gpu_pack.sh made: swindepth-gpu.xz, swindepth-vulkan.xz
# and debs/*.deb (the Vulkan loader, unpacked only when the machine has none). OUT (default
# $OUT, else bench-out) receives bench-<backend>.json and the logs.
set -uo pipefail
pack=${1:-.gpu}
out=${2:-${OUT:-bench-out}}
mkdir -p "$out"
exec > >(tee "$out/gpu_bench.log") 2>&1
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
chmod 700 "$XDG_RUNTIME_DIR"

if ! ldconfig -p | grep -q 'libvulkan\.so\.1'; then
    echo "no Vulkan loader: unpacking $pack/debs"
    for f in "$pack"/debs/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
# NVIDIA's container runtime puts its ICD outside the loader's search path.
icds=$(ls /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json 2>/dev/null | grep -i nvidia || true)
if [ -z "$icds" ] && [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
    export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
    export __EGL_VENDOR_LIBRARY_FILENAMES=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
fi
echo "== machine"
uname -m
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>/dev/null || echo "nvidia-smi: none"
echo "Vulkan ICDs: ${VK_DRIVER_FILES:-$(ls /usr/share/vulkan/icd.d /etc/vulkan/icd.d 2>/dev/null | tr '\n' ' ')}"

bin=$(mktemp -d)
status=0
# Each backend gets at most 290 s: shader compilation and autotuning come first (warm-up).
for backend in gpu vulkan; do
    device=$([ "$backend" = gpu ] && echo wgpu || echo vulkan)
    if [ ! -f "$pack/swindepth-$backend.xz" ]; then
        echo "== $device: $pack/swindepth-$backend.xz missing, skipped"
        continue
    fi
    xz -dc "$pack/swindepth-$backend.xz" >"$bin/swindepth-$backend"
    chmod +x "$bin/swindepth-$backend"
    echo "== $device ($backend build)"
    timeout 290 "$bin/swindepth-$backend" bench --device "$device" --warmup 2 --iterations 5 \
        --json "$out/bench-$device.json" || { echo "$device: exit $?"; status=1; }
done
exit $status
