#!/usr/bin/env bash
# Fuzzing (cargo-fuzz, libFuzzer with AddressSanitizer, the nightly toolchain): each target of
# fuzz/ runs for FUZZ_SECONDS (default 45) from the corpus kept in fuzz/corpus/<target>, two at
# a time on the machine's two cores, after replaying every input kept in fuzz/regressions/<target>.
# A crash fails the stage; its input is copied into fuzz/regressions/<target>/ to be committed,
# so it is replayed on every later run.
#   codec       the CAN Simple codec on any frame (parse, decode, emit round trip)
#   cycle       the control cycle on any frames, lateness and law outputs (finite, within the
#               limits, only stop frames after a stop)
#   scenario    the scenario parser on any text (an error, never a panic; the run's bounds hold)
#   controller  the paper's controller on any measurements (finite commands, zero after a fault)
# Installs the nightly toolchain and cargo-fuzz if missing. Fails loudly; never skips.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${FUZZ_SECONDS:-45}
CARGO_FUZZ_VERSION=0.13.2

rustup toolchain install nightly --profile minimal
if ! cargo +nightly fuzz --version 2>/dev/null | grep -q "$CARGO_FUZZ_VERSION"; then
    # Built with the project's stable toolchain: cargo-fuzz itself needs no nightly.
    cargo install cargo-fuzz --locked --version "$CARGO_FUZZ_VERSION"
fi
targets=(codec cycle scenario controller)
cd fuzz
cargo +nightly fuzz build
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t" "regressions/$t" "artifacts/$t"
    # The kept crashes first: each must run clean now.
    if compgen -G "regressions/$t/*" > /dev/null; then
        cargo +nightly fuzz run "$t" regressions/$t/* -- -runs=1 > "artifacts/$t/regressions.log" 2>&1 ||
            { tail -30 "artifacts/$t/regressions.log" >&2; echo "fuzz $t: a kept regression input fails again" >&2; exit 1; }
    fi
done

run() { # run TARGET: fuzz for $secs, keep a crash as a regression
    local t=$1 work
    work=$(mktemp -d)
    cp -r "corpus/$t/." "$work/"
    if cargo +nightly fuzz run "$t" "$work" -- -max_total_time="$secs" -rss_limit_mb=2048 -print_final_stats=1 \
        > "artifacts/$t/fuzz.log" 2>&1; then
        echo "fuzz $t: $(grep -E '^stat::number_of_executed_units' "artifacts/$t/fuzz.log" | awk '{print $2}') runs in ${secs} s, no crash ($(ls "$work" | wc -l) corpus inputs)"
        rm -rf "$work"
        return 0
    fi
    tail -40 "artifacts/$t/fuzz.log" >&2
    for a in artifacts/"$t"/crash-* artifacts/"$t"/leak-* artifacts/"$t"/timeout-* artifacts/"$t"/oom-*; do
        [ -e "$a" ] && cp "$a" "regressions/$t/" && echo "fuzz $t: kept $a as fuzz/regressions/$t/$(basename "$a")" >&2
    done
    rm -rf "$work"
    return 1
}

fail=0
for pair in "codec cycle" "scenario controller"; do
    pids=()
    for t in $pair; do
        run "$t" & pids+=($!)
    done
    for p in "${pids[@]}"; do
        wait "$p" || fail=1
    done
done
[ "$fail" -eq 0 ] || { echo "fuzzing found a crash (inputs kept in fuzz/regressions/)" >&2; exit 1; }
echo "fuzzing: passed"
