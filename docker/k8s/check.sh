#!/usr/bin/env bash
# Offline checks of the Kubernetes manifests in docker/k8s (no cluster needed; README.md beside this file says
# what is and is not covered). Run from anywhere: docker/k8s/check.sh. Exits non-zero on the first failure.
#
#   1. yamllint --strict (.yamllint beside this file)
#   2. kubernetes-validate --strict: each manifest against the JSON schemas of every Kubernetes version in
#      K8S_VERSIONS, unknown fields rejected; and, where kubectl is installed, `kubectl kustomize` output too
#   3. check_manifests.py: drain arithmetic, probe ports/paths, selectors, kustomization.yaml's list
#   4. checkov (policy checks for Kubernetes), a few checks skipped with the reasons below
#   5. self-checks: broken copies written to a temp dir must be refused by 2, 3 and 4
#
# The tools come from PyPI into the venv .venv-k8s at the repository root, pinned by requirements.txt; it is
# (re)built when requirements.txt changes. PYTHON picks the interpreter for it (default python3).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
venv="$root/.venv-k8s"
python="${PYTHON:-python3}"
# The oldest and newest versions these manifests are meant for, and those between (all bundled by
# kubernetes-validate 1.37.0, which has 1.25 to 1.37; 1.25 lacks the PDB's unhealthyPodEvictionPolicy).
K8S_VERSIONS="${K8S_VERSIONS:-1.30.0 1.31.0 1.32.0 1.33.0 1.34.0 1.35.0 1.36.0 1.37.0}"

manifests=(deployment.yaml service-rest.yaml service-grpc.yaml service-grpc-headless.yaml pdb.yaml hpa.yaml)

# checkov checks skipped, each for a reason that holds for a manifest meant to be adapted at deploy time:
#   CKV_K8S_14 image tag "latest": the tag (and registry) is set per cluster with kustomize `images:` (README.md)
#   CKV_K8S_43 image digest: same; pin a digest there (newTag or digest) for production
#   CKV_K8S_15 imagePullPolicy Always: IfNotPresent lets a locally loaded pedcast:latest (kind, minikube) run;
#              with a pinned tag or digest IfNotPresent is what one wants
#   CKV_K8S_21 default namespace: the namespace is chosen at apply time (kubectl apply -k ... -n NAMESPACE)
#   CKV2_K8S_6 NetworkPolicy: which clients may connect depends on the cluster (and its CNI); none is shipped
checkov_skips="CKV_K8S_14,CKV_K8S_43,CKV_K8S_15,CKV_K8S_21,CKV2_K8S_6"

step() { printf '\n== %s\n' "$*"; }
die() { printf 'check.sh: FAILED: %s\n' "$*" >&2; exit 1; }

# --- the venv -------------------------------------------------------------------------------------------------
stamp="$venv/.installed"
want="$(sha256sum "$here/requirements.txt" | cut -d' ' -f1)"
if [[ ! -x "$venv/bin/python" || ! -f "$stamp" || "$(cat "$stamp")" != "$want" ]]; then
    step "installing the validators into $venv (requirements.txt)"
    rm -rf "$venv"
    "$python" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$here/requirements.txt"
    echo "$want" >"$stamp"
fi
vpy="$venv/bin/python"
kv=("$venv/bin/kubernetes-validate")
printf 'tools: kubernetes-validate %s, %s, checkov %s\n' \
    "$("${kv[0]}" --version 2>&1 | tr -d '\n')" "$("$venv/bin/yamllint" --version)" "$("$venv/bin/checkov" --version)"

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# checkov, offline: --skip-download keeps it from asking Prisma Cloud for guidelines (it would retry, then go on).
run_checkov() {
    "$venv/bin/checkov" --quiet --compact --skip-download --framework kubernetes --skip-check "$checkov_skips" "$@"
}

# --- 1. yamllint ----------------------------------------------------------------------------------------------
step "yamllint --strict"
(cd "$here" && "$venv/bin/yamllint" --strict -c .yamllint "${manifests[@]}" kustomization.yaml)
echo "yamllint: ${#manifests[@]} manifests and kustomization.yaml clean"

# --- 2. schemas -----------------------------------------------------------------------------------------------
step "kubernetes-validate --strict, Kubernetes $K8S_VERSIONS"
for v in $K8S_VERSIONS; do
    (cd "$here" && "${kv[@]}" --strict --quiet -k "$v" "${manifests[@]}") || die "schema validation against $v"
    echo "kubernetes $v: ${#manifests[@]} manifests valid (strict)"
done
if command -v kubectl >/dev/null; then
    kubectl kustomize "$here" >"$tmp/rendered.yaml"
    objects="$(grep -c '^kind:' "$tmp/rendered.yaml")"
    for v in ${K8S_VERSIONS%% *} ${K8S_VERSIONS##* }; do
        "${kv[@]}" --strict --quiet -k "$v" "$tmp/rendered.yaml" || die "kubectl kustomize output against $v"
    done
    echo "kubectl kustomize: $objects objects rendered, valid (strict) against ${K8S_VERSIONS%% *} and ${K8S_VERSIONS##* }"
else
    echo "kubectl not found: kustomization.yaml not rendered (check_manifests.py still checks its resource list)"
fi

# --- 3. what the schemas cannot say ---------------------------------------------------------------------------
step "check_manifests.py (drain arithmetic, probes, selectors)"
"$vpy" "$here/check_manifests.py" "$here"

# --- 4. policy ------------------------------------------------------------------------------------------------
step "checkov (skipped: $checkov_skips)"
status=0
run_checkov -d "$here" >"$tmp/checkov.out" 2>&1 || status=$?
grep -v '^[[:space:]]*$' "$tmp/checkov.out" || true
[[ $status -eq 0 ]] || die "checkov found policy failures (exit $status)"

# --- 5. self-checks: each check above must refuse a broken copy -----------------------------------------------
step "self-checks on broken copies in $tmp"
# (a) a misspelled field: strict schema validation must refuse it, naming the field.
sed 's/^\( *\)readinessProbe:/\1readinesProbe:/' "$here/deployment.yaml" >"$tmp/typo.yaml"
grep -q readinesProbe "$tmp/typo.yaml" || die "self-check: the typo was not written"
if "${kv[@]}" --strict --quiet -k "${K8S_VERSIONS##* }" "$tmp/typo.yaml" >"$tmp/typo.out" 2>&1; then
    die "self-check: kubernetes-validate accepted a Deployment with 'readinesProbe'"
fi
grep -q "'readinesProbe' was unexpected" "$tmp/typo.out" || { cat "$tmp/typo.out"; die "self-check: refused, but not for the typo"; }
echo "ok: kubernetes-validate refused the misspelled field: $(grep -o "Additional properties.*" "$tmp/typo.out")"
# (b) a wrong type.
sed 's/^  replicas: 3$/  replicas: three/' "$here/deployment.yaml" >"$tmp/type.yaml"
if "${kv[@]}" --strict --quiet -k "${K8S_VERSIONS##* }" "$tmp/type.yaml" >/dev/null 2>&1; then
    die "self-check: kubernetes-validate accepted 'replicas: three'"
fi
echo "ok: kubernetes-validate refused replicas: three"
# (c) a grace period shorter than the drain, and a liveness probe on a path pedcast does not serve.
mkdir "$tmp/drain"
cp "$here"/*.yaml "$tmp/drain/"
sed -i 's/^\( *\)terminationGracePeriodSeconds: .*/\1terminationGracePeriodSeconds: 20/; s#path: /healthz#path: /health#' "$tmp/drain/deployment.yaml"
if "$vpy" "$here/check_manifests.py" "$tmp/drain" >"$tmp/drain.out"; then
    die "self-check: check_manifests.py accepted a 20 s grace period and /health"
fi
if ! { grep -q 'terminationGracePeriodSeconds 20 <' "$tmp/drain.out" && grep -q "path '/health'" "$tmp/drain.out"; }; then
    cat "$tmp/drain.out"
    die "self-check: check_manifests.py refused, but not for both faults"
fi
echo "ok: check_manifests.py refused them:"
grep '^FAIL' "$tmp/drain.out" | sed 's/^/    /'
# (d) a writable root filesystem and privilege escalation: checkov must fail.
mkdir "$tmp/priv"
sed 's/readOnlyRootFilesystem: true/readOnlyRootFilesystem: false/; s/allowPrivilegeEscalation: false/allowPrivilegeEscalation: true/' \
    "$here/deployment.yaml" >"$tmp/priv/deployment.yaml"
if run_checkov -d "$tmp/priv" >"$tmp/priv.out" 2>&1; then
    die "self-check: checkov accepted a writable root filesystem and privilege escalation"
fi
if ! { grep -q CKV_K8S_22 "$tmp/priv.out" && grep -q CKV_K8S_20 "$tmp/priv.out"; }; then
    cat "$tmp/priv.out"
    die "self-check: checkov failed, but not on CKV_K8S_22/20"
fi
echo "ok: checkov refused them: $(grep -oE 'CKV_K8S_(20|22): "[^"]*"' "$tmp/priv.out" | sort -u | paste -sd ';')"

printf '\ncheck.sh: all Kubernetes manifest checks passed\n'
