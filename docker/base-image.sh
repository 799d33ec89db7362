#!/usr/bin/env bash
# Build a Debian bookworm + Python 3.11 base image from Debian's packages alone,
# for machines that reach Debian and PyPI but no image registry (CI here).
# A plant with registry access needs none of this: the Dockerfile defaults to
# python:3.11-slim.
#
#   docker/base-image.sh [NAME]        (default loopscope-base:bookworm)
#
# Needs root, debootstrap and a running dockerd. Skips the build when NAME
# already exists: the image is kept with dockerd's storage between runs.
set -euo pipefail
name=${1:-loopscope-base:bookworm}

if docker image inspect "$name" >/dev/null 2>&1; then
  echo "base-image: $name exists, kept"
  exit 0
fi

# The same Debian mirror apt uses on this machine.
mirror=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
mirror=${mirror:-http://deb.debian.org/debian}

root=$(mktemp -d /var/tmp/loopscope-base.XXXXXX)
trap 'rm -rf "$root"' EXIT
echo "base-image: debootstrap bookworm from $mirror"
debootstrap --variant=minbase --include=python3.11,python3-pip,python3-venv,ca-certificates \
  bookworm "$root" "$mirror" >"$root.log" 2>&1 || { tail -n 30 "$root.log"; exit 1; }
rm -f "$root.log"

# This machine's CA bundle (it may hold a CA its egress needs); the local CAs
# too, so that an update-ca-certificates inside a later build keeps them.
cp /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/ca-certificates.crt"
if compgen -G '/usr/local/share/ca-certificates/*' >/dev/null; then
  cp -r /usr/local/share/ca-certificates/. "$root/usr/local/share/ca-certificates/"
fi
# A container is the environment: pip may install into the system Python, as
# on python:3.11-slim, and `python`/`pip` name it.
rm -f "$root"/usr/lib/python3*/EXTERNALLY-MANAGED
ln -sf python3 "$root/usr/bin/python"
ln -sf pip3 "$root/usr/bin/pip"
rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/* "$root"/tmp/*

tar -C "$root" -c . | docker import \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'ENV LANG=C.UTF-8' \
  --change 'CMD ["python3"]' \
  - "$name" >/dev/null
echo "base-image: $name built"
