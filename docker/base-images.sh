#!/usr/bin/env bash
# Makes sure the base image the Dockerfiles start from (BASE_IMAGE, default debian:bookworm-slim) is in the local
# image store: present already, pulled if a registry answers, otherwise made here from Debian's packages with
# debootstrap (root and the debootstrap package needed), trimmed the way Debian's own slim images are
# (no docs, man pages, locales, apt lists or caches), and imported under that name. Used by `make image`.
set -euo pipefail

HERE="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=docker/engine.sh
source "$HERE/engine.sh"
BASE_IMAGE="${BASE_IMAGE:-debian:bookworm-slim}"
SUITE="${DEBIAN_SUITE:-bookworm}"
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"

if "$ENGINE" image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
    echo "base image $BASE_IMAGE: present"
    exit 0
fi
if timeout 60 "$ENGINE" pull -q "$BASE_IMAGE" >/dev/null 2>&1; then
    echo "base image $BASE_IMAGE: pulled"
    exit 0
fi
command -v debootstrap >/dev/null || { echo "no registry answers for $BASE_IMAGE and debootstrap is not installed (apt-get install debootstrap)" >&2; exit 1; }

ROOTFS="$(mktemp -d)"
trap 'rm -rf "$ROOTFS"' EXIT
echo "base image $BASE_IMAGE: no registry answers; making it with debootstrap ($SUITE from $MIRROR)"
debootstrap --variant=minbase "$SUITE" "$ROOTFS" "$MIRROR" >"$ROOTFS.log" 2>&1 || { tail -20 "$ROOTFS.log" >&2; exit 1; }
rm -f "$ROOTFS.log"
# What Debian's slim images exclude, kept excluded for the packages later Dockerfile steps install.
cat >"$ROOTFS/etc/dpkg/dpkg.cfg.d/slim" <<'CFG'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
path-include /usr/share/locale/locale.alias
path-exclude /usr/share/lintian/*
CFG
cat >"$ROOTFS/etc/apt/apt.conf.d/slim" <<'CFG'
APT::Install-Recommends "false";
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/*.bin || true"; };
CFG
find "$ROOTFS/usr/share/doc" -mindepth 2 ! -name copyright -delete 2>/dev/null || true
find "$ROOTFS/usr/share/doc" -mindepth 1 -type d -empty -delete 2>/dev/null || true
find "$ROOTFS/usr/share/locale" -mindepth 1 -maxdepth 1 ! -name locale.alias -exec rm -rf {} +
rm -rf "$ROOTFS"/usr/share/{man,info,lintian}/* "$ROOTFS"/var/cache/apt/* "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/var/log/*
tar -C "$ROOTFS" --numeric-owner -c . | "$ENGINE" import \
    --change 'CMD ["bash"]' \
    --change "LABEL org.opencontainers.image.description=\"Debian $SUITE minbase, made locally by pedcast's docker/base-images.sh with debootstrap\"" \
    - "$BASE_IMAGE" >/dev/null
echo "base image $BASE_IMAGE: made ($("$ENGINE" image inspect --format '{{.Size}}' "$BASE_IMAGE" | awk '{printf "%.0f MB", $1/1e6}'))"
