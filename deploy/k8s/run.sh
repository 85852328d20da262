#!/bin/bash
# Apply the four Jobs of gazeline-jobs.yaml one after the other, each after the previous one
# completed (kubectl wait); stops at the first that fails. NAMESPACE defaults to the current one.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
ns=(${NAMESPACE:+-n "$NAMESPACE"})
split_dir="$(mktemp -d)"
trap 'rm -rf "$split_dir"' EXIT
# One file per Job, in order.
awk -v d="$split_dir" 'BEGIN{n=0; f=sprintf("%s/%d.yaml", d, n)} /^---$/{n++; f=sprintf("%s/%d.yaml", d, n); next} {print > f}' \
    "$here/gazeline-jobs.yaml"
for f in "$split_dir"/*.yaml; do
    name=$(awk '/^  name:/{print $2; exit}' "$f")
    kubectl "${ns[@]}" delete job "$name" --ignore-not-found
    kubectl "${ns[@]}" apply -f "$f"
    kubectl "${ns[@]}" wait --for=condition=complete --timeout=24h "job/$name"
done
