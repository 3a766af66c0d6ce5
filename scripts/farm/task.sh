#!/usr/bin/env bash
# One Slurm array task of scripts/farm/submit.sh: build render step number
# $SLURM_ARRAY_TASK_ID of $WORK/steps.txt (and what it needs, from the shared cache).
set -euo pipefail
STEP=$(sed -n "${SLURM_ARRAY_TASK_ID}p" "$WORK/steps.txt")
exec "$VTEX" build "$MANIFEST" --cache "$CACHE" --out "$WORK/task-$SLURM_ARRAY_TASK_ID" --target "$STEP"
