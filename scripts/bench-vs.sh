#!/usr/bin/env bash
# Speed against an earlier build, measured in one session: this machine's speed varies two- to
# threefold between days, so only benchmarks run alternately on the same day compare.
#
#   bash scripts/bench-vs.sh REV [ROUNDS] [FILTER]
#
# Builds REV's `step` benchmark in a worktree (with REV's own build settings) and this tree's,
# then runs them in turn ROUNDS times (default 4), REV first in odd rounds and this tree first in
# even ones (ABBA), and prints each round's criterion medians, the median over rounds, the
# ratio of speeds to REV, and the median over rounds of each round's ratio.
# - Without FILTER: REV's `paper_scenario_20s/f64` and this tree's `paper_scenario_20s/f64` and
#   `f64_streamed`, all as ratios to REV's `f64`, and as simulated seconds per wall second (the
#   run is 20 s of simulated time).
# - With FILTER (a criterion filter, a regular expression): both builds run the benchmarks it
#   selects, and each is the ratio to REV's benchmark of the same name.
# - ROUND_S=S (environment): each benchmark measured for S seconds a round after 0.3 s of
#   warm-up, instead of criterion's 5 s after 3 s. Short rounds put the two builds' runs seconds
#   apart rather than tens of seconds, which this machine's drift needs; take more of them.
set -euo pipefail
cd "$(dirname "$0")/.."
rev="${1:?usage: bash scripts/bench-vs.sh REV [ROUNDS] [FILTER]}"
rounds="${2:-4}"
filter="${3:-}"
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
ref_filter=${filter:-'paper_scenario_20s/f64$'}
cur_filter=${filter:-'paper_scenario_20s/f64(_streamed)?$'}
times=()
if [ -n "${ROUND_S:-}" ]; then
  times=(--warm-up-time 0.3 --measurement-time "$ROUND_S" --nresamples 2000)
fi
run_ref() { (cd "$wt/host-sim" && "$ref" --bench "$ref_filter" --noplot "${times[@]}") | sed "s|^|ref $1 |" >>"$log"; }
run_cur() { (cd host-sim && "$cur" --bench "$cur_filter" --noplot "${times[@]}") | sed "s|^|cur $1 |" >>"$log"; }
for r in $(seq 1 "$rounds"); do
  echo "round $r/$rounds" >&2
  if [ $((r % 2)) -eq 1 ]; then run_ref "$r"; run_cur "$r"; else run_cur "$r"; run_ref "$r"; fi
done

python3 - "$log" "$rev" "$filter" <<'EOF'
import re, statistics, sys
path, rev, filtered = sys.argv[1], sys.argv[2], sys.argv[3] != ""
unit = {"ns": 1e-6, "µs": 1e-3, "us": 1e-3, "ms": 1.0, "s": 1e3}
runs, name = {}, None
for line in open(path):
    who, rnd, rest = line.split(" ", 2)
    # A benchmark's name starts its line (criterion puts its result on the same line when the
    # name is short, on the next when it is long).
    m = re.match(r"([A-Za-z]\S*)", rest)
    if m and m.group(1) not in ("Benchmarking", "Found", "Warning:", "change:", "time:", "thrpt:"):
        name = m.group(1)
    t = re.search(r"time:\s+\[\S+ \S+ (\S+) (\S+) \S+ \S+\]", rest)
    if t and name:
        runs.setdefault((who, name), []).append(float(t.group(1)) * unit[t.group(2)])
        name = None
if not runs:
    sys.exit("no criterion results in " + path)
def t(ms):  # a time in the unit criterion would print it in
    return next(f"{ms / f:.4g} {u}" for f, u in ((1e3, "s"), (1, "ms"), (1e-3, "us"), (1e-6, "ns")) if ms >= f or u == "ns")
print(f"{'build':<5} {'benchmark':<40} {'rounds':<56} median       ratio to {rev}  (median of the rounds' ratios)")
for (who, name), ms in sorted(runs.items(), key=lambda kv: (kv[0][1], kv[0][0] != "ref")):
    base = runs.get(("ref", name if filtered else "paper_scenario_20s/f64"))
    med = statistics.median(ms)
    ratio = f"x{statistics.median(base) / med:.3f}" if base else "-"
    # Round by round (the two builds ran minutes apart): steadier when the machine drifts.
    if base and len(base) == len(ms):
        ratio += f"  (x{statistics.median(b / c for b, c in zip(base, ms)):.3f})"
    rate = f" ({20e3 / med:.0f} s/s)" if name.startswith("paper_scenario_20s/") else ""
    # Many rounds: their range and quartiles instead of each.
    each = ', '.join(t(x) for x in ms) if len(ms) <= 12 else (
        f"{len(ms)} rounds, {t(min(ms))} .. {t(max(ms))}, quartiles "
        + " / ".join(t(q) for q in statistics.quantiles(ms, n=4)))
    print(f"{who:<5} {name:<40} {each:<56} {t(med)}{rate}  {ratio}")
EOF
