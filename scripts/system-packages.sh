#!/usr/bin/env bash
# The Debian packages the tests need, in one place (issue 24): `make test` and `make check` install what `test`
# lacks, `.ci/run` what `ci` lacks (the tests' and the deployment test's, the fuzzers' compiler). Where nothing
# can install (not root, no sudo, no apt-get), it stops at once with the exact command to run.
#
#   scripts/system-packages.sh install test|ci    # install what is missing, or stop with the command
#   scripts/system-packages.sh check test|ci      # exit 1 and print the command if anything is missing
#   scripts/system-packages.sh list test|ci       # the package names, one per line (the Needs line of the README, which tests/it/readme.rs holds to it)
set -euo pipefail

# package: what says it is there. A command on PATH, a file (starting with /), a Python import (py:module), or an
# import by Debian's /usr/bin/python3 (debian-py:module).
TEST=(
    "make:make"
    "gcc:cc"
    "libc6-dev:/usr/include/stdio.h"
    # Debian's own python3 must make environments: .venv-sumo is made by /usr/bin/python3 (it sees Debian's libsumo),
    # and a python3 earlier on PATH (pyenv's, say) would answer for ensurepip without it.
    "python3-venv:debian-py:ensurepip"
    "python3-pip:py-pip"
    "curl:curl"
    "jq:jq"
    # clients/python/tests/test_aio.py makes a self-signed certificate for its TLS server with the openssl command.
    "openssl:openssl"
    "chromium:${PEDCAST_CHROMIUM:-/usr/bin/chromium}"
    "chromium-driver:${PEDCAST_CHROMEDRIVER:-/usr/bin/chromedriver}"
    # tests/it/sumo.rs: SUMO (sumo, netconvert, and libsumo and traci for Debian's python3) drives a Session from
    # clients/sumo/bridge.py.
    "sumo:sumo"
    # netconvert validates its inputs against the schemas in $SUMO_HOME/data/xsd, which sumo-tools ships: sumo only
    # recommends it, and an install without recommends would leave netconvert failing ("invalid document structure").
    "sumo-tools:/usr/share/sumo/data/xsd"
)
CI=(
    "${TEST[@]}"
    # make fuzz: libfuzzer-sys builds libFuzzer from its C++ sources.
    "g++:c++"
    # make deploy-test: podman (with runc: crun cannot start containers on machines like these), debootstrap for
    # the base image where no registry answers, wrk for the REST load; container-to-container DNS (HAProxy finds
    # the replicas by name) needs netavark and aardvark-dns, which podman only recommends.
    "podman:podman"
    "runc:runc"
    "netavark:/usr/lib/podman/netavark"
    "aardvark-dns:/usr/lib/podman/aardvark-dns"
    # netavark sets up a container's network with iptables, which nothing above depends on: without it, a build
    # step that reaches the network fails with "netavark: No such file or directory".
    "iptables:iptables"
    "debootstrap:debootstrap"
    "wrk:wrk"
)

usage() {
    sed -n '2,9p' "$0" >&2
    exit 2
}

[[ $# -eq 2 ]] || usage
action=$1
case $2 in
    test) wanted=("${TEST[@]}") ;;
    ci) wanted=("${CI[@]}") ;;
    *) usage ;;
esac

present() {
    local probe=$1
    case $probe in
        /*) [[ -e $probe ]] ;;
        py:*) python3 -c "import ${probe#py:}" 2>/dev/null ;;
        debian-py:*) [[ -x /usr/bin/python3 ]] && /usr/bin/python3 -c "import ${probe#debian-py:}" 2>/dev/null ;;
        py-pip) python3 -m pip --version >/dev/null 2>&1 ;;
        *) command -v "$probe" >/dev/null 2>&1 ;;
    esac
}

if [[ $action == list ]]; then
    for entry in "${wanted[@]}"; do echo "${entry%%:*}"; done
    exit 0
fi

missing=()
for entry in "${wanted[@]}"; do
    present "${entry#*:}" || missing+=("${entry%%:*}")
done
((${#missing[@]})) || exit 0

command="apt-get update && apt-get install -y ${missing[*]}"
sudo=""
if [[ $(id -u) -ne 0 ]]; then
    command="sudo apt-get update && sudo apt-get install -y ${missing[*]}"
    sudo="sudo -n"
fi
can_install() {
    command -v apt-get >/dev/null 2>&1 && { [[ -z $sudo ]] || sudo -n true 2>/dev/null; }
}
if [[ $action == install ]] && can_install; then
    echo "installing the system packages the tests need: ${missing[*]}" >&2
    $sudo apt-get update -q
    $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}"
    exit 0
fi
echo "missing system packages: ${missing[*]}" >&2
echo "run: $command" >&2
exit 1
