# Sourced by docker/*.sh and the Makefile's image targets: picks the container engine that actually works here,
# not the one that happens to be on PATH (a `docker` client without a daemon is common), and its compose command.
#   ENGINE   podman or docker (override: CONTAINER_ENGINE=docker)
#   COMPOSE  the compose command for that engine: docker compose, or podman-compose (the pinned one of
#            .venv-deploy, `make venv-deploy`, before one on PATH)
# For podman it passes docker/containers.conf (runtime runc, explicit ulimits: what podman needs on machines
# without systemd where crun cannot start containers) unless CONTAINERS_CONF is set already or runc is missing.

_pedcast_docker_dir="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

_pedcast_engine_works() {
    case "$1" in
        podman) command -v podman >/dev/null && podman info >/dev/null 2>&1 ;;
        docker) command -v docker >/dev/null && docker info >/dev/null 2>&1 ;;
        *) return 1 ;;
    esac
}

if [[ -z "${CONTAINERS_CONF:-}" ]] && command -v runc >/dev/null; then
    export CONTAINERS_CONF="$_pedcast_docker_dir/containers.conf"
fi

if [[ -n "${CONTAINER_ENGINE:-}" ]]; then
    ENGINE="$CONTAINER_ENGINE"
    _pedcast_engine_works "$ENGINE" || { echo "CONTAINER_ENGINE=$ENGINE does not work here ($ENGINE info failed)" >&2; return 1 2>/dev/null || exit 1; }
elif _pedcast_engine_works podman; then
    ENGINE=podman
elif _pedcast_engine_works docker; then
    ENGINE=docker
else
    echo "no working container engine: neither \`podman info\` nor \`docker info\` succeeds (apt-get install podman runc)" >&2
    return 1 2>/dev/null || exit 1
fi

if [[ "$ENGINE" == docker ]] && docker compose version >/dev/null 2>&1; then
    COMPOSE=(docker compose)
elif [[ "$ENGINE" == podman ]] && [[ -x "$_pedcast_docker_dir/../.venv-deploy/bin/podman-compose" ]]; then
    COMPOSE=("$(cd "$_pedcast_docker_dir/.." && pwd)/.venv-deploy/bin/podman-compose")
elif [[ "$ENGINE" == podman ]] && command -v podman-compose >/dev/null; then
    COMPOSE=(podman-compose)
elif command -v docker-compose >/dev/null; then
    COMPOSE=(docker-compose)
else
    COMPOSE=()
fi
export ENGINE
