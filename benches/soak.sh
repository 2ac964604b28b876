#!/usr/bin/env bash
# A soak: one long training on the smoke config with its resident memory and open files sampled
# along the way, to show that neither grows with the episodes (docs/performance.md, "Soak").
#   benches/soak.sh OUT_CSV [EPISODES=500000] [EVERY_S=10] [extra train flags...]
# Writes OUT_CSV (seconds, episodes logged, VmRSS in MB, open files) and leaves the run in
# OUT_CSV's folder as soak_run/. Build first: cargo build --release.
set -euo pipefail
cd "$(dirname "$0")/.."
csv="$1"; episodes="${2:-500000}"; every="${3:-10}"; shift $(( $# < 3 ? $# : 3 ))
BIN="$(realpath "${CARGO_TARGET_DIR:-target}/release/uav-marl")"
run="$(dirname "$csv")/soak_run"
rm -rf "$run"
"$BIN" train --config configs/smoke.toml --episodes "$episodes" --eval-episodes 100 --render-at "$episodes" \
  --set train.log_every_episodes=5000 --set train.checkpoint_every_episodes=50000 --out "$run" "$@" \
  >"$run.log" 2>&1 &
pid=$!
echo "seconds,episodes,rss_mb,open_files" >"$csv"
start=$(date +%s)
while kill -0 "$pid" 2>/dev/null; do
  rss_kb="$(awk '/^VmRSS/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)"
  fds="$(ls "/proc/$pid/fd" 2>/dev/null | wc -l || true)"
  logged="$( (tail -n 1 "$run/metrics.csv" | cut -d, -f1) 2>/dev/null || true)"
  [[ "$logged" =~ ^[0-9]+$ ]] || logged=0
  echo "$(( $(date +%s) - start )),$logged,$(( ${rss_kb:-0} / 1024 )),$fds" >>"$csv"
  sleep "$every"
done
wait "$pid" || { echo "soak: the training failed, see $run.log" >&2; exit 1; }
echo "soak: $(tail -n 1 "$csv"); the run is in $run"
