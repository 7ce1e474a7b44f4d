#!/usr/bin/env bash
# Mesa's lavapipe, a Vulkan driver that runs on the CPU, from Debian 12's packages: what lets the
# wgpu backend's test (tests/wgpu.rs) run on a machine without a GPU.
#   scripts/lavapipe.sh     install (if needed) and print the Vulkan device wgpu will find
# Pinned by the distribution: Debian 12 (bookworm) ships Mesa 22.3.x; another major version is
# refused rather than tested against. Needs root to install.
set -euo pipefail
icd=/usr/share/vulkan/icd.d/lvp_icd.x86_64.json
if [ ! -f "$icd" ]; then
    if [ "$(id -u)" != 0 ]; then echo "lavapipe: needs root to install mesa-vulkan-drivers" >&2; exit 1; fi
    echo "lavapipe: installing mesa-vulkan-drivers from Debian"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi
version=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)
case "$version" in
    22.3.*) ;;
    *) echo "lavapipe: mesa-vulkan-drivers $version, not the 22.3 series this project tests with" >&2; exit 1 ;;
esac
echo "lavapipe: mesa-vulkan-drivers $version ($icd)"
