#!/usr/bin/env bash
# Speed against an earlier build, measured in one session: this machine's speed varies two- to
# threefold between days, so only benchmarks run alternately on the same day compare.
#
#   bash scripts/bench-vs.sh REV [ROUNDS]
#
# Builds REV's `step` benchmark in a worktree (with REV's own build settings) and this tree's,
# then runs them in turn ROUNDS times (default 4): REV's `paper_scenario_20s/f64` and this
# tree's `paper_scenario_20s/f64` and `f64_streamed`. Prints each round's criterion medians,
# the median over rounds and the ratios to REV, as simulated seconds per wall second (the run
# is 20 s of simulated time).
set -euo pipefail
cd "$(dirname "$0")/.."
rev="${1:?usage: bash scripts/bench-vs.sh REV [ROUNDS]}"
rounds="${2:-4}"
sha="$(git rev-parse --verify "$rev^{commit}")"
wt="target/bench-vs/src-${sha:0:12}"
if [ ! -d "$wt" ]; then
  mkdir -p target/bench-vs
  git worktree add --detach -q "$wt" "$sha"
fi

bench_exe() { # DIR TARGET_DIR: the path of the built `step` benchmark
  (cd "$1" && CARGO_TARGET_DIR="$2" cargo bench -p host-sim --bench step --no-run \
    --message-format=json 2>/dev/null) |
    python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "step" and m.get("executable"):
        print(m["executable"])'
}
echo "building $rev (${sha:0:12}) and this tree's benchmark" >&2
ref="$(bench_exe "$wt" "$PWD/target/bench-vs/target")"
cur="$(bench_exe . "$PWD/target")"
[ -x "$ref" ] && [ -x "$cur" ] || { echo "a benchmark did not build" >&2; exit 1; }

log=target/bench-vs/rounds.log
: >"$log"
for r in $(seq 1 "$rounds"); do
  echo "round $r/$rounds" >&2
  (cd "$wt/host-sim" && "$ref" --bench 'paper_scenario_20s/f64$' --noplot) | sed "s|^|ref $r |" >>"$log"
  (cd host-sim && "$cur" --bench 'paper_scenario_20s/f64(_streamed)?$' --noplot) | sed "s|^|cur $r |" >>"$log"
done

python3 - "$log" "$rev" <<'EOF'
import re, statistics, sys
path, rev = sys.argv[1], sys.argv[2]
unit = {"ns": 1e-6, "µs": 1e-3, "us": 1e-3, "ms": 1.0, "s": 1e3}
runs, name = {}, None
for line in open(path):
    who, rnd, rest = line.split(" ", 2)
    m = re.match(r"(paper_scenario_20s/\S+)", rest)
    if m:
        name = m.group(1)
    t = re.search(r"time:\s+\[\S+ \S+ (\S+) (\S+) \S+ \S+\]", rest)
    if t and name:
        runs.setdefault((who, name), []).append(float(t.group(1)) * unit[t.group(2)])
if not runs:
    sys.exit("no criterion results in " + path)
base = statistics.median(runs[("ref", "paper_scenario_20s/f64")])
print(f"{'build':<5} {'benchmark':<32} {'rounds (ms)':<40} median      ratio to {rev} f64")
for (who, name), ms in sorted(runs.items()):
    med = statistics.median(ms)
    print(f"{who:<5} {name:<32} {' '.join(f'{x:.1f}' for x in ms):<40} "
          f"{med:.2f} ms ({20e3 / med:.0f} s/s)  x{base / med:.3f}")
EOF
