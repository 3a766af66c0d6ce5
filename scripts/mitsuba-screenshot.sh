#!/usr/bin/env bash
# The README's Mitsuba picture: the bush texel of figure 4 baked at 128^3, exported at level 6
# with `vtex export --to mitsuba`, rendered by Mitsuba 3 (scalar_rgb) unchanged, written to
# fixtures/pipelines/images/mitsuba-bush.png. Needs `pip install mitsuba` (not the tests).
# Usage: scripts/mitsuba-screenshot.sh [spp]
set -euo pipefail
cd "$(dirname "$0")/.."
SPP=${1:-64}
cargo build --release -q
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
target/release/vtex bake fixtures/samples/bush.obj -r 128 -o "$T/bush.vtex" -q
target/release/vtex export "$T/bush.vtex" --to mitsuba -o "$T/bush" --level 6 --spp "$SPP" --size 256
python3 - "$T/bush/scene.xml" fixtures/pipelines/images/mitsuba-bush.png <<'PY'
import sys, time
import mitsuba as mi
mi.set_variant("scalar_rgb")
# Mitsuba 3's SGGX sampling drops a few invalid samples with a warning each (upstream, see
# mitsuba3 issue 1728); keep the log to errors.
mi.set_log_level(mi.LogLevel.Error)
start = time.time()
image = mi.render(mi.load_file(sys.argv[1]))
mi.util.write_bitmap(sys.argv[2], image)
print(f"{sys.argv[2]}: rendered by Mitsuba {mi.__version__} in {time.time() - start:.1f} s")
PY
