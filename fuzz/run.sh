#!/usr/bin/env bash
# Run every fuzz target for RUNS executions (default 1,000,000) under a 2 GB RSS limit and a
# 10 s per-input timeout, growing fuzz/corpus/TARGET; prints one summary line per target. The
# corpus is not in git: a target whose folder is missing starts from the seeds `seed_corpus`
# writes from the committed fixtures.
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
set -euo pipefail
cd "$(dirname "$0")"
runs=${RUNS:-1000000}
targets=${*:-leaves texel patches scene manifest mesh cache_entry image}
cargo +nightly fuzz build -O
for t in $targets; do
    [ -d "corpus/$t" ] || { cargo run -q --release --bin seed_corpus > /dev/null; break; }
done
for t in $targets; do
    log=$(mktemp)
    start=$(date +%s)
    if cargo +nightly fuzz run -O "$t" -- -runs="$runs" -rss_limit_mb=2048 -timeout=10 \
        -max_len=65536 -print_final_stats=1 >"$log" 2>&1; then
        status=ok
    else
        status="FAILED (see fuzz/artifacts/$t)"
    fi
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 || true)
    echo "$t: $status, $execs executions in $(( $(date +%s) - start )) s, $cov"
    rm -f "$log"
done
