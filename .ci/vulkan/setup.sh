#!/usr/bin/env bash
# Install Mesa's software Vulkan driver (lavapipe) so `ti.init(arch=ti.vulkan)`
# works headless on a machine without a GPU.  Idempotent; run as root.
#
#   bash .ci/vulkan/setup.sh           # install if missing, then self-check
#   eval "$(bash .ci/vulkan/setup.sh --env)"   # also export VK_ICD_FILENAMES
#
# Prints (with --env) `export VK_ICD_FILENAMES=...` pinning the loader to
# lavapipe, which keeps results deterministic if other ICDs are installed.
set -euo pipefail

PKGS=(mesa-vulkan-drivers libvulkan1 vulkan-tools)
missing=()
for p in "${PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    [ "$(id -u)" = 0 ] || { echo "[vulkan-setup] need root to install ${missing[*]}" >&2; exit 1; }
    echo "[vulkan-setup] installing: ${missing[*]}" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/tmp/vulkan-apt.log 2>&1 \
        || { tail -n 30 /tmp/vulkan-apt.log >&2; echo "[vulkan-setup] apt-get install failed" >&2; exit 1; }
fi

ICD=""
for f in /usr/share/vulkan/icd.d/lvp_icd.x86_64.json /usr/share/vulkan/icd.d/lvp_icd.*.json; do
    [ -f "$f" ] && { ICD="$f"; break; }
done
[ -n "$ICD" ] || { echo "[vulkan-setup] lavapipe ICD json not found in /usr/share/vulkan/icd.d" >&2; exit 1; }

# Self-check: the loader must enumerate lavapipe.
if ! VK_ICD_FILENAMES="$ICD" vulkaninfo --summary 2>/dev/null | grep -qi 'llvmpipe'; then
    echo "[vulkan-setup] vulkaninfo does not list llvmpipe with VK_ICD_FILENAMES=$ICD" >&2
    exit 1
fi
echo "[vulkan-setup] lavapipe OK ($ICD)" >&2
if [ "${1:-}" = "--env" ]; then
    echo "export VK_ICD_FILENAMES=$ICD"
fi
