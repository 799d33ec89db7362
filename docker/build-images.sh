#!/usr/bin/env bash
# Build the images CI runs, without any image registry: the base from Debian's
# packages (docker/base-image.sh, kept between runs), the service image and the
# PostgreSQL image on it. A plant with registry access uses `docker build .` and
# `docker compose up --build` instead (README "Deployment").
#
#   docker/build-images.sh     (names from LOOPSCOPE_BASE_IMAGE, LOOPSCOPE_IMAGE,
#                               LOOPSCOPE_DB_IMAGE; defaults below)
set -euo pipefail
cd "$(dirname "$0")/.."
base=${LOOPSCOPE_BASE_IMAGE:-loopscope-base:bookworm}
image=${LOOPSCOPE_IMAGE:-loopscope:ci}
db_image=${LOOPSCOPE_DB_IMAGE:-loopscope-postgres:ci}

bash docker/base-image.sh "$base"

# pip inside the build reaches its index the way this machine's pip does: the
# index settings from the environment or pip's config files are passed on
# (file:// indexes and find-links are local folders the build cannot see, so
# they are left out; with none set pip uses PyPI). The build shares the host's
# network, proxies included, and the base holds the host's CA bundle.
pip_setting() {  # $1 = pip option name; env PIP_* first, then pip's config files
  local env_name
  env_name=PIP_$(printf '%s' "$1" | tr 'a-z-' 'A-Z_')
  if [ -n "${!env_name:-}" ]; then printf '%s\n' "${!env_name}"; return; fi
  local section
  for section in install global; do
    python3 -m pip config get "$section.$1" 2>/dev/null && return
  done
  return 0
}
remote_only() { tr ' ' '\n' | grep -E '^https?://' | paste -sd ' ' - || true; }

args=(--network host --build-arg "BASE_IMAGE=$base")
index=$(pip_setting index-url | remote_only)
extra=$(pip_setting extra-index-url | remote_only)
trusted=$(pip_setting trusted-host)
timeout=$(pip_setting default-timeout)
[ -n "$index" ] && args+=(--build-arg "PIP_INDEX_URL=$index")
[ -n "$extra" ] && args+=(--build-arg "PIP_EXTRA_INDEX_URL=$extra")
[ -n "$trusted" ] && args+=(--build-arg "PIP_TRUSTED_HOST=$trusted")
[ -n "$timeout" ] && args+=(--build-arg "PIP_DEFAULT_TIMEOUT=$timeout")
for v in HTTP_PROXY HTTPS_PROXY NO_PROXY http_proxy https_proxy no_proxy; do
  [ -n "${!v:-}" ] && args+=(--build-arg "$v=${!v}")
done
echo "build-images: pip index ${index:-PyPI (default)}${extra:+, extra $extra}"

build() {  # $1 = tag, $2 = context; quiet unless it fails
  local log t0
  log=$(mktemp)
  t0=$SECONDS
  if ! docker build "${args[@]}" -t "$1" "$2" >"$log" 2>&1; then
    tail -n 40 "$log"; rm -f "$log"
    echo "build-images: building $1 from $2 failed" >&2
    return 1
  fi
  rm -f "$log"
  echo "build-images: $1 built ($((SECONDS - t0)) s)"
}
build "$image" .
build "$db_image" docker/postgres
