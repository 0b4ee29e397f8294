#!/usr/bin/env bash
# System packages Canary needs beyond pip: Chromium (+ chromedriver) for the browser tests, a Vulkan
# device for ManiSkill (SAPIEN needs one even for state observations with rendering off), PostgreSQL for
# the PostgreSQL half of the tests (scripts/test-postgres.sh starts a throwaway cluster; no service is
# enabled or started here), and docker-compose (v1, Python) so the tests can validate docker-compose.yml.
#
# Vulkan: SAPIEN needs VK_KHR_external_semaphore_fd, which Mesa's lavapipe (a CPU Vulkan driver) has only
# from Mesa 24.3. Debian bookworm ships 22.3.6, so we fetch mesa-vulkan-drivers from bookworm-backports into
# a private apt state (the system's apt configuration is not touched), unpack it into .vulkan/ in the project
# and write an ICD file with absolute paths. rl/envs/vulkan.py points VK_ICD_FILENAMES at .vulkan/lvp_icd.json when
# that file exists and the variable is unset. The system libvulkan1 (the loader) and libllvm15 come from
# bookworm itself.
#
# Idempotent and quiet when everything is present. Without apt (not Debian/Ubuntu) it prints what is needed
# and exits 0, so `make install` still succeeds.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VULKAN_DIR="$ROOT/.vulkan"
ICD="$VULKAN_DIR/lvp_icd.json"
BACKPORTS_URI="${CANARY_BACKPORTS_URI:-http://deb.debian.org/debian}"

say() { echo "system-deps: $*" >&2; }

manual_instructions() {
    cat >&2 <<'EOF'
system-deps: apt-get is not available here; install these yourself:
  - Chromium and a matching chromedriver (only for the browser tests).
  - PostgreSQL server binaries (initdb, pg_ctl) for the PostgreSQL half of the tests, and docker-compose
    to validate docker-compose.yml; without them those tests skip and say why.
  - For ManiSkill: the Vulkan loader (libvulkan1 / vulkan-loader) and a Vulkan driver that offers
    VK_KHR_external_semaphore_fd: an NVIDIA driver, or Mesa's lavapipe (mesa-vulkan-drivers / vulkan-swrast)
    at version 24.3 or newer. Point VK_ICD_FILENAMES at the driver's ICD json if it is not found by default.
EOF
}

if ! command -v apt-get >/dev/null 2>&1 || ! command -v dpkg >/dev/null 2>&1; then
    manual_instructions
    exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        say "not root and no sudo: cannot install Debian packages; run this script as root"
        manual_instructions
        exit 0
    fi
fi

installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }

missing=()
for pkg in chromium chromium-driver libvulkan1 libllvm15 postgresql docker-compose; do
    installed "$pkg" || missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ]; then
    say "installing ${missing[*]}"
    $SUDO apt-get update -qq
    # Where services may start, the package starts a cluster of its own; the tests never use it: stop it.
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
    if [[ " ${missing[*]} " == *" postgresql "* ]] && command -v pg_lsclusters >/dev/null 2>&1; then
        pg_lsclusters -h 2>/dev/null | while read -r version cluster _; do
            $SUDO pg_ctlcluster "$version" "$cluster" stop 2>/dev/null || true
        done
    fi
fi

lavapipe_lib() { find "$VULKAN_DIR/root" -name 'libvulkan_lvp.so' 2>/dev/null | head -n 1; }

if [ -f "$ICD" ] && [ -n "$(lavapipe_lib)" ]; then
    exit 0
fi

codename="$(. /etc/os-release 2>/dev/null && echo "${VERSION_CODENAME:-}")"
if [ "$codename" != "bookworm" ]; then
    # Newer Debian/Ubuntu releases ship lavapipe >= 24.3 in their main archive.
    if ! installed mesa-vulkan-drivers; then
        say "installing mesa-vulkan-drivers (needs Mesa >= 24.3 for ManiSkill)"
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers >/dev/null
    fi
    exit 0
fi

say "fetching Mesa lavapipe from bookworm-backports into .vulkan/ (bookworm's own 22.3.6 is too old)"
APT_ALT="$VULKAN_DIR/apt"
mkdir -p "$APT_ALT/lists/partial" "$APT_ALT/cache/archives/partial" "$VULKAN_DIR/root"
echo "deb $BACKPORTS_URI bookworm-backports main" >"$APT_ALT/sources.list"
apt_alt=(-o "Dir::Etc::SourceList=$APT_ALT/sources.list" -o "Dir::Etc::SourceParts=/dev/null"
    -o "Dir::State::Lists=$APT_ALT/lists" -o "Dir::Cache=$APT_ALT/cache" -o "Debug::NoLocking=1" -o "APT::Sandbox::User=root")
apt-get "${apt_alt[@]}" update -qq
version="$(apt-cache "${apt_alt[@]}" madison mesa-vulkan-drivers | awk -F'|' '$3 ~ /backports/ {gsub(/ /,"",$2); print $2; exit}')"
if [ -z "$version" ]; then
    say "bookworm-backports offers no mesa-vulkan-drivers; ManiSkill will not find a Vulkan device"
    exit 0
fi
(cd "$APT_ALT" && apt-get "${apt_alt[@]}" download -qq "mesa-vulkan-drivers=$version")
deb="$(ls "$APT_ALT"/mesa-vulkan-drivers_*.deb | head -n 1)"
dpkg-deb -x "$deb" "$VULKAN_DIR/root"
rm -f "$deb"
lib="$(lavapipe_lib)"
if [ -z "$lib" ]; then
    say "the backports package holds no libvulkan_lvp.so; ManiSkill will not find a Vulkan device"
    exit 0
fi
api_version="$(sed -n 's/.*"api_version": *"\([^"]*\)".*/\1/p' "$VULKAN_DIR"/root/usr/share/vulkan/icd.d/lvp_icd*.json | head -n 1)"
cat >"$ICD" <<EOF
{
    "ICD": {
        "api_version": "${api_version:-1.3.0}",
        "library_path": "$lib"
    },
    "file_format_version": "1.0.0"
}
EOF
say "lavapipe $version ready: $ICD"
