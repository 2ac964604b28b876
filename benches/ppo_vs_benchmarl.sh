#!/usr/bin/env bash
# Our MAPPO's training speed beside BenchMARL's MAPPO on the same task model, in one sitting
# (docs/performance.md, "MAPPO against BenchMARL's"):
#   PYTHON=/path/to/venv/bin/python benches/ppo_vs_benchmarl.sh OUT_DIR
# PYTHON must have benchmarl (1.5) and this project's Python package (`pip install ./python`).
# Runs `cargo bench --bench ppo` (ours at E = 1,024 and 4,096, the environment alone beside
# it), then benches/benchmarl_fps.py at E = 1,024 and 4,096 in our rollout's shape and once in
# BenchMARL's own; writes OUT_DIR/ours.txt and OUT_DIR/benchmarl.jsonl. Nothing else should run.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:?usage: benches/ppo_vs_benchmarl.sh OUT_DIR}"
py="${PYTHON:-python3}"
"$py" -c "import benchmarl, uav_marl" || { echo "ppo_vs_benchmarl: $py lacks benchmarl or uav_marl" >&2; exit 1; }
mkdir -p "$out"
cargo bench --bench ppo 2>&1 | tee "$out/ours.txt"
: >"$out/benchmarl.jsonl"
for args in "--envs 1024" "--envs 4096 --iterations 4" "--shape benchmarl"; do
  # shellcheck disable=SC2086
  "$py" benches/benchmarl_fps.py $args | tee -a "$out/benchmarl.jsonl"
done
echo "ppo_vs_benchmarl: $out/ours.txt (criterion's elem/s are environment steps/s), $out/benchmarl.jsonl (frames_per_s)"
