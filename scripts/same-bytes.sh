#!/usr/bin/env bash
# Builds every figure pipeline of fixtures/pipelines with two vtex binaries, each into its own
# fresh output folder (`vtex build --out`), and compares every file they write byte for byte
# (build state aside, which names the binary's version). Exit 1 on any difference.
#   scripts/same-bytes.sh OLD_VTEX NEW_VTEX [MANIFEST...]
set -euo pipefail
old=$1 new=$2
shift 2
cd "$(dirname "$0")/.."
manifests=("$@")
[ ${#manifests[@]} -gt 0 ] || manifests=(fixtures/pipelines/*.toml)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
status=0
for m in "${manifests[@]}"; do
    name=$(basename "$m" .toml)
    for side in old new; do
        bin=${!side}
        "$bin" -q build "$m" --out "$work/$side/$name" --no-cache > /dev/null
    done
    count=0
    while IFS= read -r f; do
        count=$((count + 1))
        if ! cmp -s "$work/old/$name/$f" "$work/new/$name/$f"; then
            echo "differs: $name/$f"
            status=1
        fi
    done < <(cd "$work/old/$name" && find . -type f -not -path './.vtex-build/*' | sort)
    extra=$(comm -13 <(cd "$work/old/$name" && find . -type f -not -path './.vtex-build/*' | sort) \
        <(cd "$work/new/$name" && find . -type f -not -path './.vtex-build/*' | sort))
    [ -z "$extra" ] || { echo "only the new binary wrote: $extra"; status=1; }
    echo "$name: $count files compared"
done
exit $status
