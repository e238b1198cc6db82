#!/usr/bin/env bash
# `make image`: build the deployment image (docker/Dockerfile) and print its name and size. Idempotent: an image
# whose recorded inputs (the hash of everything the Dockerfile copies) match the checkout is kept as it is.
# With a Docker engine: `docker build`. Without one: buildah (chroot isolation), on a Debian 12 base made here with
# mmdebstrap and tagged as the Dockerfile's FROM image when local storage lacks it (no registry is contacted; to use
# the official base, `buildah pull docker.io/library/debian:bookworm-slim` first).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
IMAGE="${TOOLGEN_IMAGE:-localhost/toolgen:jazzy}"
BASE="docker.io/library/debian:bookworm-slim"  # the FROM of docker/Dockerfile, fully qualified
log() { printf '[image] %s\n' "$*" >&2; }

# What the image is made of: the Dockerfile and every file it copies (as .dockerignore leaves them).
inputs_hash() {
  find docker/Dockerfile docker/wheels requirements.txt pyproject.toml README.md scripts/setup.sh ros2_ws/src src data \
    -type f -not -path '*/__pycache__/*' -not -name '*.pyc' -not -path '*.egg-info/*' -print0 \
    | sort -z | xargs -0 sha256sum | sha256sum | cut -c1-16
}

# The CPU torch wheel, when this machine has it (pip's find-links), goes into the context: PyPI's torch is CUDA.
for dir in ${PIP_FIND_LINKS:-/opt/wheels}; do
  for wheel in "$dir"/torch-2.13.0*cp311*x86_64.whl; do
    if [ -f "$wheel" ] && [ ! -f "docker/wheels/$(basename "$wheel")" ]; then
      cp "$wheel" docker/wheels/ && log "staged $wheel"
      trap 'rm -f docker/wheels/torch-*.whl' EXIT  # a 180 MB copy: not left in the checkout after the build
    fi
  done
done
INPUTS="$(inputs_hash)"
# The CA bundle pip trusts here (a TLS-intercepting network): a build secret, not a layer.
SECRET=()
[ -n "${PIP_CERT:-}" ] && [ -f "$PIP_CERT" ] && SECRET=(--secret "id=pip_ca,src=$PIP_CERT")

if command -v docker >/dev/null 2>&1 && docker info >/dev/null 2>&1; then
  ENGINE=docker
  current="$(docker image inspect --format '{{index .Config.Labels "toolgen.inputs"}}' "$IMAGE" 2>/dev/null || true)"
  if [ "$current" != "$INPUTS" ]; then
    DOCKER_BUILDKIT=1 docker build "${SECRET[@]}" -f docker/Dockerfile --build-arg "TOOLGEN_INPUTS=$INPUTS" -t "$IMAGE" .
  fi
  size="$(docker image inspect --format '{{.Size}}' "$IMAGE")"
else
  ENGINE=buildah
  missing=()
  for tool in buildah podman mmdebstrap; do command -v "$tool" >/dev/null 2>&1 || missing+=("$tool"); done
  if [ ${#missing[@]} -gt 0 ]; then
    log "no Docker engine; installing ${missing[*]} (Debian packages)"
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
      buildah podman mmdebstrap uidmap fuse-overlayfs >/dev/null
  fi
  # Containers here cannot set resource limits; builds share the host network (pip reaches the registry).
  if [ -z "${CONTAINERS_CONF:-}" ]; then
    export CONTAINERS_CONF="$ROOT/.cache/containers.conf"
    mkdir -p "$(dirname "$CONTAINERS_CONF")"
    printf '[containers]\ndefault_ulimits = []\n' > "$CONTAINERS_CONF"
  fi
  current="$(buildah inspect --type image --format '{{index .OCIv1.Config.Labels "toolgen.inputs"}}' "$IMAGE" \
    2>/dev/null || true)"
  if [ "$current" != "$INPUTS" ]; then
    if ! buildah inspect --type image "$BASE" >/dev/null 2>&1; then
      log "making the base $BASE with mmdebstrap (Debian 12 minbase, ~1 min)"
      rootfs="$(mktemp -d)/rootfs.tar"
      mmdebstrap --quiet --variant=minbase bookworm "$rootfs"
      podman import --quiet "$rootfs" "$BASE" >/dev/null
      rm -rf "$(dirname "$rootfs")"
    fi
    buildah bud --isolation chroot --layers --pull=never "${SECRET[@]}" -f docker/Dockerfile \
      --build-arg "TOOLGEN_INPUTS=$INPUTS" -t "$IMAGE" .
  fi
  size="$(podman image inspect --format '{{.Size}}' "$IMAGE")"
fi
log "engine $ENGINE, inputs $INPUTS"
printf '{"image": "%s", "size_mb": %d, "inputs": "%s", "engine": "%s"}\n' "$IMAGE" $((size / 1000000)) "$INPUTS" \
  "$ENGINE"
