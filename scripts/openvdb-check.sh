#!/usr/bin/env bash
# Export a fixture texel with `vtex export` and read it back with OpenVDB's own library:
# vdb_print lists the grids, scripts/check_openvdb.py compares every value with the Mitsuba
# grids of the same level. Needs Debian's libopenvdb-tools and python3-openvdb (.ci/run
# installs them). Usage: scripts/openvdb-check.sh [path/to/vtex]
set -euo pipefail
cd "$(dirname "$0")/.."
VTEX=${1:-target/debug/vtex}
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
"$VTEX" bake fixtures/samples/bush.obj -r 64 -o "$T/bush.vtex" -q
"$VTEX" bake fixtures/samples/lawn.obj -r 32 --cyclic -o "$T/lawn.vtex" -q
for t in bush lawn; do
    for level in 3 5; do
        "$VTEX" export "$T/$t.vtex" --to vdb -o "$T/$t-$level.vdb" --level $level -q
        "$VTEX" export "$T/$t.vtex" --to mitsuba -o "$T/$t-$level" --level $level -q
        vdb_print "$T/$t-$level.vdb" > "$T/print.txt"
        grep -q "^density *float" "$T/print.txt" || { cat "$T/print.txt"; echo "vdb_print: no density grid"; exit 1; }
        /usr/bin/python3 scripts/check_openvdb.py "$T/$t-$level.vdb" "$T/$t-$level"
    done
done
