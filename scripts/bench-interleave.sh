#!/usr/bin/env bash
# Two vtex binaries' `vtex bench WHAT` interleaved: OLD, NEW, OLD, NEW, ... N rounds, each run
# `--repeat 1 --json` in its own work folder, then per case the ratio of the medians of every
# `*seconds` figure (new / old), their geometric mean and the cases above 1.05. Benchmarks
# measure on this machine; nothing here asserts a time.
#
#   scripts/bench-interleave.sh OLD_BIN NEW_BIN render 3 [OUT_DIR]
set -euo pipefail
old=$1 new=$2 what=$3 rounds=$4 out=${5:-target/bench-interleave}
mkdir -p "$out"
root=$(cd "$(dirname "$0")/.." && pwd)
for i in $(seq 1 "$rounds"); do
    for side in old new; do
        bin=$old
        [ "$side" = new ] && bin=$new
        "$bin" bench "$what" --repeat 1 --json --assets "$root/../shared/assets" \
            --fixtures "$root/fixtures" --work "$out/work-$side" > "$out/$what-$side-$i.json"
        echo "$what $side $i done $(date +%T)" >&2
    done
done
python3 - "$out" "$what" <<'EOF'
import glob, json, math, statistics, sys
out, what = sys.argv[1], sys.argv[2]
def runs(side):
    figures = {}
    for f in sorted(glob.glob(f"{out}/{what}-{side}-*.json")):
        for case in json.load(open(f)):
            for key, value in case.items():
                if key.endswith("seconds") and isinstance(value, (int, float)):
                    figures.setdefault((case["case"], key), []).append(value)
    return figures
old, new = runs("old"), runs("new")
ratios = []
for k in sorted(old):
    if k in new and statistics.median(old[k]) > 0:
        r = statistics.median(new[k]) / statistics.median(old[k])
        ratios.append(r)
        print(f"{k[0]:44s} {k[1]:16s} old {statistics.median(old[k]):8.4f} new {statistics.median(new[k]):8.4f} ratio {r:6.3f}")
if ratios:
    gm = math.exp(sum(map(math.log, ratios)) / len(ratios))
    print(f"geometric mean {gm:.3f}; {sum(r > 1.05 for r in ratios)} of {len(ratios)} above 1.05")
EOF
