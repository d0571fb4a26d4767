#!/usr/bin/env bash
# Make SAPIEN render on a CPU-only Debian 12 machine, without touching system packages.
#
# Debian 12's lavapipe (Mesa 22.3) lacks VK_KHR_external_semaphore_fd, which SAPIEN 3 needs
# (haosulab/SAPIEN#194); Mesa >= 24.3 has it. We download bookworm-backports' mesa-vulkan-drivers,
# unpack it under $MBABENCH_VULKAN_DIR (default ~/.cache/mbabench-vulkan) and write an ICD file
# that scripts/env.sh points VK_ICD_FILENAMES at. Idempotent: a second run does nothing.
# On a machine with an NVIDIA GPU this is skipped and SAPIEN uses the NVIDIA driver as usual.
set -euo pipefail
D="${MBABENCH_VULKAN_DIR:-$HOME/.cache/mbabench-vulkan}"
ICD="$D/lvp_icd_local.json"
VERSION="${MBABENCH_MESA_VERSION:-25.0.7-2~bpo12+1}"

if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
  echo "install-vulkan: NVIDIA GPU present, using its Vulkan driver"; exit 0
fi
if [ -f "$ICD" ] && [ -f "$(python3 -c 'import json,sys;print(json.load(open(sys.argv[1]))["ICD"]["library_path"])' "$ICD")" ]; then
  echo "install-vulkan: lavapipe already at $D"; exit 0
fi
if ! grep -q "bookworm" /etc/os-release 2>/dev/null; then
  echo "install-vulkan: not Debian 12 (bookworm); install a Mesa >= 24.3 lavapipe yourself or use a GPU" >&2; exit 0
fi
SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
dpkg -s libvulkan1 >/dev/null 2>&1 || { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq --no-install-recommends libvulkan1; }

mkdir -p "$D/lists/partial" "$D/cache/archives/partial" "$D/debs"
URI=$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
URI=${URI:-http://deb.debian.org/debian}
echo "deb [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] $URI bookworm-backports main" > "$D/sources.list"
O=(-o "Dir::Etc::SourceList=$D/sources.list" -o Dir::Etc::SourceParts=/nonexistent -o "Dir::State::Lists=$D/lists" -o "Dir::Cache=$D/cache")
apt-get "${O[@]}" update -qq
(cd "$D/debs" && apt-get "${O[@]}" download "mesa-vulkan-drivers=$VERSION")
rm -rf "$D/lvp.tmp" && dpkg -x "$D"/debs/mesa-vulkan-drivers_*.deb "$D/lvp.tmp" && rm -rf "$D/lvp" && mv "$D/lvp.tmp" "$D/lvp"
python3 - "$D" <<'PY'
import json, os, sys
d = sys.argv[1]
src = os.path.join(d, "lvp/usr/share/vulkan/icd.d/lvp_icd.json")
j = json.load(open(src))
j["ICD"]["library_path"] = os.path.join(d, "lvp/usr/lib/x86_64-linux-gnu/libvulkan_lvp.so")
tmp = os.path.join(d, ".lvp_icd_local.json.tmp")
json.dump(j, open(tmp, "w"))
os.replace(tmp, os.path.join(d, "lvp_icd_local.json"))
PY
echo "install-vulkan: lavapipe $VERSION unpacked to $D"
