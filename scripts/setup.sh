#!/usr/bin/env bash
# One-command setup of racer on Debian/Ubuntu:
#   1. Debian packages: torcs, torcs-data (1.3.7), libplib-dev, g++, dpkg-dev,
#      postgresql (the tests start a throwaway server of it for racer.tune's shared storage),
#      xvfb and xdotool (rendering instances, env.camera: TORCS's windowed race on a private X server)
#   2. racer's scr_server robot, built from native/ against Debian's torcs
#      headers (native/build.sh; the source package is fetched once and cached)
#   3. the Python package in .venv (torch pinned to the 2.13.0 CPU build)
# Idempotent: a second run checks each step and skips what is done.
# Needs root (or sudo) only for apt.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
repo="$(pwd)"

as_root() {
    if [ "$(id -u)" -eq 0 ]; then "$@"
    elif command -v sudo >/dev/null; then sudo "$@"
    else echo "setup.sh: '$*' needs root; run this script as root or install sudo" >&2; exit 1
    fi
}

packages=(torcs torcs-data libplib-dev g++ dpkg-dev python3-venv postgresql xvfb xdotool)
missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "setup.sh: installing ${missing[*]}"
    as_root apt-get update -q
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}"
else
    echo "setup.sh: Debian packages present (${packages[*]})"
fi

# The robot's headers come from Debian's torcs source package: enable deb-src
# for this suite when apt has none (skipped once the headers are cached).
if ! ls "${RACER_CACHE:-$HOME/.cache/racer}"/torcs-headers-* >/dev/null 2>&1 &&
   ! apt-get source --print-uris torcs 2>/dev/null | grep -qF .dsc; then
    . /etc/os-release
    if [ "${ID:-}" = ubuntu ]; then
        uri=http://archive.ubuntu.com/ubuntu components="main universe" key=ubuntu-archive-keyring.gpg
    else
        uri=http://deb.debian.org/debian components=main key=debian-archive-keyring.gpg
    fi
    echo "setup.sh: enabling deb-src for ${VERSION_CODENAME:?} (/etc/apt/sources.list.d/racer-deb-src.sources)"
    printf 'Types: deb-src\nURIs: %s\nSuites: %s\nComponents: %s\nSigned-By: /usr/share/keyrings/%s\n' \
        "$uri" "$VERSION_CODENAME" "$components" "$key" |
        as_root tee /etc/apt/sources.list.d/racer-deb-src.sources >/dev/null
    as_root apt-get update -q
fi
native/build.sh

python="${PYTHON:-python3}"
[ -x .venv/bin/python ] || "$python" -m venv .venv
stamp=.venv/.racer-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    echo "setup.sh: installing the racer Python package into .venv"
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[dev]"
    touch "$stamp"
else
    echo "setup.sh: Python package already installed in .venv"
fi

.venv/bin/python -m racer.doctor
