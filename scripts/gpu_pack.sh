#!/usr/bin/env bash
# Packs what scripts/gpu_bench.sh needs on a GPU machine without network, into .gpu/
# (ignored by git): the release binary built with `--features gpu` (WGSL) and with
# `--features vulkan` (SPIR-V), stripped and xz-compressed (about 23 MB each), and the
# Vulkan loader packages as .debs. Run it in the repository's root on an x86-64 Debian or
# Ubuntu machine; each build takes about 20 minutes on 2 cores the first time.
set -euo pipefail
cd "$(dirname "$0")/.."
out=.gpu
mkdir -p "$out/debs"
# .gpu/ is in .gitignore.
for feature in gpu vulkan; do
    # Separate target folders: each feature set builds its own burn.
    cargo build --release --features "$feature" --bin swindepth --target-dir "target/$feature"
    strip -o "$out/swindepth-$feature" "target/$feature/release/swindepth"
    xz -T0 -6 -f "$out/swindepth-$feature"
done
# The Vulkan loader (libvulkan1) and the GL dispatch libraries NVIDIA's Vulkan ICD loads.
lists=$(mktemp -d)
trap 'rm -rf "$lists"' EXIT
apt_opts=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 "-oDir::State::Lists=$lists")
mkdir -p "$lists/partial"
apt-get "${apt_opts[@]}" update >/dev/null
(cd "$out/debs" && apt-get "${apt_opts[@]}" download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
ls -l "$out" "$out/debs"
