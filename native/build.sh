#!/usr/bin/env bash
# Build racer's scr_server TORCS robot and lay out a TORCS library overlay.
#
#   native/build.sh [OVERLAY_DIR]     (default: <repo>/build/torcs)
#
# 1. Headers: Debian's torcs source package (`apt-get source torcs`; the
#    deb-src entry is enabled by scripts/setup.sh). Only the header folders are
#    kept, cached in ${RACER_CACHE:-~/.cache/racer}, so later builds need no
#    network.
# 2. Compiles native/scr_server/*.cpp against them and links the installed
#    libtgf.so and librobottools.so.
# 3. OVERLAY_DIR/lib mirrors /usr/lib/x86_64-linux-gnu/torcs with symlinks and
#    adds drivers/scr_server/scr_server.so; racer passes it to torcs-bin as -L.
#    Nothing is written to system folders.
# Idempotent: a second run with unchanged sources does nothing.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(dirname "$here")"
overlay="${1:-$repo/build/torcs}"
cache="${RACER_CACHE:-$HOME/.cache/racer}"
torcs_lib="${TORCS_LIBDIR:-/usr/lib/x86_64-linux-gnu/torcs}"
version="$(dpkg-query -W -f='${Version}' torcs 2>/dev/null || true)"
[ -n "$version" ] || { echo "build.sh: Debian's torcs package is not installed; run scripts/setup.sh" >&2; exit 1; }
headers="$cache/torcs-headers-${version//[:+~]/_}"

fetch_headers() {
    local work
    work="$(mktemp -d)"
    trap 'rm -rf "$work"' RETURN
    if ! apt-get source --print-uris torcs 2>/dev/null | grep -qF .dsc; then
        echo "build.sh: apt has no deb-src entry for torcs; run scripts/setup.sh (it enables one)" >&2
        exit 1
    fi
    echo "build.sh: fetching Debian's torcs source package (once; about 400 MB)"
    (cd "$work" && apt-get source -q torcs >/dev/null 2>&1) || {
        echo "build.sh: 'apt-get source torcs' failed; check network access to deb.debian.org" >&2; exit 1; }
    local src
    src="$(find "$work" -maxdepth 1 -type d -name 'torcs-*' | head -n 1)"
    mkdir -p "$headers.tmp"
    for d in interfaces libs/tgf libs/robottools libs/math linux; do
        mkdir -p "$headers.tmp/$d"
        find "$src/src/$d" -maxdepth 1 -name '*.h' -exec cp {} "$headers.tmp/$d/" \;
    done
    mv "$headers.tmp" "$headers"   # atomic: a half-copied cache is never used
}

[ -d "$headers" ] || fetch_headers

mkdir -p "$overlay/lib/drivers/scr_server" "$repo/build/obj"
so="$overlay/lib/drivers/scr_server/scr_server.so"
sources=("$here"/scr_server/*.cpp)
if [ ! -f "$so" ] || [ -n "$(find "$here/scr_server" "$0" -newer "$so" -print -quit)" ]; then
    mkdir -p "$repo/build/obj/inc" && ln -sfn "$headers/libs/math" "$repo/build/obj/inc/tmath"
    g++ -std=c++17 -O2 -fPIC -shared -Wall -Wextra -Wno-unused-parameter \
        -I"$headers/interfaces" -I"$headers/libs/tgf" -I"$headers/libs/robottools" \
        -I"$headers/linux" -I"$repo/build/obj/inc" \
        "${sources[@]}" -o "$so.tmp" \
        -L"$torcs_lib/lib" -lrobottools -ltgf -Wl,-rpath,"$torcs_lib/lib"
    mv "$so.tmp" "$so"
    echo "build.sh: built $so"
fi

# Mirror the installed TORCS library folder; our robot sits beside the stock ones.
for entry in "$torcs_lib"/*; do
    name="$(basename "$entry")"
    [ "$name" = drivers ] && continue
    ln -sfn "$entry" "$overlay/lib/$name"
done
for entry in "$torcs_lib"/drivers/*; do
    ln -sfn "$entry" "$overlay/lib/drivers/$(basename "$entry")"
done
echo "build.sh: TORCS overlay ready at $overlay (torcs $version)"
