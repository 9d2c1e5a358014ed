#!/usr/bin/env bash
# The 8-hour soaks of the README: scenarios/soak.toml (the paper's scenario with real drives'
# sensing) with the 256- and the 6561-node networks, with 2 % frame loss and delays
# (scenarios/soak-lossy.toml), and the noiseless paper scenario, each for 8 simulated hours (one
# CSV row per 10 simulated minutes). Each run checks the soak's figures and exits 1 when one
# fails. Takes about 2 + 12 + 2 + 2 minutes on one core.
set -euo pipefail
cd "$(dirname "$0")/.."
hours=${1:-8}
secs=$((hours * 3600))
cargo build --release -p host-sim
hs=target/release/host-sim
$hs soak scenarios/soak.toml --duration-s "$secs" --window-s 600 --out out/soak8-256
$hs soak scenarios/soak.toml --duration-s "$secs" --window-s 600 --grid-levels=-1,0,1 --out out/soak8-6561
$hs soak scenarios/soak-lossy.toml --duration-s "$secs" --window-s 600 --out out/soak8-lossy
$hs soak --duration-s "$secs" --window-s 600 --out out/soak8-paper
