#!/usr/bin/env bash
# Run a vtex build manifest on a Slurm cluster, one array task per render step (each frame, or
# each band of each frame), all sharing one HTTP build cache (bazel-remote, or nginx with
# WebDAV PUT):
#   1. one job builds what the renders need (texels, patch sets) and uploads it;
#   2. an array job, after it, renders one step per task (`vtex build --target STEP`): the
#      texels come from the cache, the frame or band is rendered and uploaded;
#   3. a last job, after the array, builds the whole manifest into OUT: every render comes
#      from the cache, the bands are merged.
# Every task keeps its own build state (WORK/task-N), so tasks never share a state file; the
# cache is what they share. Any task can be re-run anywhere: its step is deterministic.
#
# Usage: scripts/farm/submit.sh MANIFEST CACHE_URL WORK OUT   (prints the last job's id)
# Environment: VTEX (the vtex binary, on a path every node sees; default target/release/vtex),
# SBATCH_FLAGS (extra sbatch flags: partition, account, time limit).
set -euo pipefail
MANIFEST=$(realpath "$1"); CACHE=$2; WORK=$(realpath -m "$3"); OUT=$(realpath -m "$4")
VTEX=$(realpath "${VTEX:-target/release/vtex}")
HERE=$(dirname "$(realpath "$0")")
mkdir -p "$WORK/logs"
# The render steps, one per line: the array's tasks.
"$VTEX" build "$MANIFEST" --no-cache -n --json --out "$WORK/plan" | python3 -c '
import json, sys
for s in json.load(sys.stdin)["steps"]:
    if s["kind"] == "render":
        print(s["name"])' > "$WORK/steps.txt"
N=$(wc -l < "$WORK/steps.txt")
[ "$N" -gt 0 ] || { echo "submit.sh: $MANIFEST has no render steps" >&2; exit 2; }
# Stage 1: everything the renders need but the renders themselves.
NEEDS=$("$VTEX" build "$MANIFEST" --no-cache -n --json --out "$WORK/plan" | python3 -c '
import json, sys
print(" ".join("--target " + s["name"] for s in json.load(sys.stdin)["steps"] if s["kind"] not in ("render", "merge", "montage", "compare")))')
export VTEX MANIFEST CACHE WORK
J1=$(sbatch --parsable ${SBATCH_FLAGS:-} -J vtex-prepare -o "$WORK/logs/prepare.out" \
    --wrap "\"$VTEX\" build \"$MANIFEST\" --cache \"$CACHE\" --out \"$WORK/prepare\" $NEEDS")
J2=$(sbatch --parsable ${SBATCH_FLAGS:-} -J vtex-render --array=1-"$N" --dependency=afterok:"$J1" \
    -o "$WORK/logs/task-%a.out" "$HERE/task.sh")
J3=$(sbatch --parsable ${SBATCH_FLAGS:-} -J vtex-collect --dependency=afterok:"$J2" \
    -o "$WORK/logs/collect.out" \
    --wrap "\"$VTEX\" build \"$MANIFEST\" --cache \"$CACHE\" --out \"$OUT\" --json > \"$WORK/collect.json\"")
echo "$J3"
