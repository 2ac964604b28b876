#!/usr/bin/env bash
# The GPU check in one go: build with wgpu, run the wgpu tests, the env_step and updates benches
# on the GPU (MA-SAC's fused update at batch 128/256/1024 for 1, 8, 32 and 64 batched seeds), the
# batched-seeds training throughput, and the paper run with 64 seeds batched, then print one
# table.
#
#   benches/gpu.sh [OUT_DIR]        (default OUT_DIR: gpu-report; the table also goes to
#                                    OUT_DIR/table.md, every step's log beside it)
#
# Needs cargo with the crates fetched (`cargo fetch` once where the network is reachable; a
# machine without one needs CARGO_HOME from such a machine) and a Vulkan, Metal or DX12 device
# (`vulkaninfo --summary` names it; Mesa's lavapipe also works, slowly). Sized for about 10
# minutes on a 16-core machine with one GPU: the release build takes most of it from nothing.
# Environment: SEEDS_LIST (default "1 8 32 64"), EPISODES (per seed, default 256),
# UAV_MARL_BENCH_SEEDS (the update bench's seed counts, default "1,8,32,64"), PAPER_SEEDS
# (default 64; 0 skips the paper run), PAPER_TIMEOUT (seconds, default 1800: the paper run stops
# there and the table gives the episodes it reached; `train --resume OUT_DIR/paper` goes on),
# CARGO_ARGS (passed to every cargo command: `--features fusion` measures wgpu with burn's
# operation fusion, where the update runs burn's graph; use another OUT_DIR for it).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-gpu-report}"
mkdir -p "$out"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
seeds_list="${SEEDS_LIST:-1 8 32 64}"
episodes="${EPISODES:-256}"
read -r -a cargo_args <<<"${CARGO_ARGS:-}"
table="$out/table.md"
step() { # name, command...: runs the command with its log in $out/<name>.log, prints the time
    local name="$1"
    shift
    local start=$SECONDS
    if "$@" >"$out/$name.log" 2>&1; then
        echo "| $name | ok | $((SECONDS - start)) s |" >>"$out/steps.md"
    else
        echo "| $name | FAILED (see $out/$name.log) | $((SECONDS - start)) s |" >>"$out/steps.md"
        return 1
    fi
}
: >"$out/steps.md"
status=0
step build cargo build --release "${cargo_args[@]}" --benches --tests || { cat "$out/steps.md"; exit 1; }
bin=target/release/uav-marl
step wgpu-tests cargo test --release "${cargo_args[@]}" --test wgpu_parity --test wgpu_train --test wgpu_masac \
    --test wgpu_launches || status=1
export UAV_MARL_BENCH_BACKENDS=wgpu
step env-step-bench cargo bench "${cargo_args[@]}" --bench env_step -- --noplot || status=1
step updates-bench cargo bench "${cargo_args[@]}" --bench updates -- --noplot masac || status=1
unset UAV_MARL_BENCH_BACKENDS
# Batched seeds on the GPU: S seeds of the paper config as one batch, EPISODES each, updates
# from the 32nd lockstep step on (warm-up 2,048 transitions per seed).
: >"$out/seeds.md"
for s in $seeds_list; do
    start=$(date +%s.%N)
    if "$bin" train --backend wgpu --seeds "0..$s" --episodes "$episodes" --eval-episodes 10 \
        --set train.warmup_transitions=2048 --set train.buffer_capacity=100000 \
        --out "$out/seeds_$s" >"$out/seeds_$s.log" 2>&1; then
        end=$(date +%s.%N)
        awk -v s="$s" -v e="$episodes" -v a="$start" -v b="$end" \
            'BEGIN { printf "| %d | %.0f s | %.1f |\n", s, b - a, s * e / (b - a) }' >>"$out/seeds.md"
    else
        echo "| $s | FAILED (see $out/seeds_$s.log) | |" >>"$out/seeds.md"
        status=1
    fi
done
# The paper run (50,000 episodes per seed) with PAPER_SEEDS seeds batched, up to PAPER_TIMEOUT.
paper_seeds="${PAPER_SEEDS:-64}"
paper_timeout="${PAPER_TIMEOUT:-1800}"
: >"$out/paper.md"
if [ "$paper_seeds" -gt 0 ]; then
    start=$SECONDS
    code=0
    timeout "$paper_timeout" "$bin" train --backend wgpu --seeds "0..$paper_seeds" --out "$out/paper" \
        >"$out/paper.log" 2>&1 || code=$?
    wall=$((SECONDS - start))
    csv=$(find "$out/paper" -name metrics.csv 2>/dev/null | sort | head -1)
    reached=$( [ -n "$csv" ] && tail -n 1 "$csv" | cut -d, -f1 || echo 0)
    case $code in
        0) state="finished" ;;
        124) state="stopped at ${paper_timeout} s" ;;
        *) state="FAILED (see $out/paper.log)"; status=1 ;;
    esac
    awk -v s="$paper_seeds" -v e="${reached:-0}" -v w="$wall" -v st="$state" \
        'BEGIN { printf "| %d | %s | %d | %d s | %.1f |\n", s, st, e, w, s * e / (w > 0 ? w : 1) }' >>"$out/paper.md"
fi
# Criterion's medians, as throughput per second, from its estimates.
medians() { # bench group: one row per benchmark id
    find "target/criterion/$1" -path '*/new/estimates.json' 2>/dev/null | sort | while read -r f; do
        id=${f#target/criterion/$1/}
        id=${id%/new/estimates.json}
        ns=$(sed -n 's/.*"median":{"confidence_interval":{[^}]*},"point_estimate":\([0-9.e+-]*\).*/\1/p' "$f")
        echo "| $id | $ns |"
    done | grep -i wgpu || true
}
{
    echo "# GPU check ($(date -u +%F), $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null || echo 'device: see wgpu-tests.log'))"
    echo
    echo "| step | result | time |"
    echo "|---|---|---|"
    cat "$out/steps.md"
    echo
    echo "Criterion medians on wgpu (ns per iteration; env_step iterates one lockstep step of E environments, updates one update):"
    echo
    echo "| bench / size | median ns |"
    echo "|---|---|"
    medians env_step
    medians updates
    echo
    echo "MA-SAC's update with S seeds batched (one update serves every seed):"
    echo
    echo "| update | seeds | batch per seed | updates/s | seed-updates/s |"
    echo "|---|---:|---:|---:|---:|"
    # ids: masac_wgpu_S/B and masac_autodiff_wgpu_1/B (criterion writes the id's slashes as
    # underscores)
    medians updates_seeds | awk -F'|' '{ gsub(/ /, "", $2); n = split($2, id, "/"); k = split(id[n - 1], f, "_");
        kind = index($2, "autodiff") ? "burn autodiff graph" : "fused"; s = f[k];
        printf "| %s | %d | %d | %.2f | %.2f |\n", kind, s, id[n], 1e9 / $3, s * 1e9 / $3 }' 
    echo
    echo "Batched seeds on wgpu, paper config, $episodes episodes per seed:"
    echo
    echo "| seeds | wall | episodes/s (all seeds) |"
    echo "|---|---|---|"
    cat "$out/seeds.md"
    echo
    echo "The paper run (configs/paper.toml, 50,000 episodes per seed) with the seeds batched:"
    echo
    echo "| seeds | state | episodes per seed reached | wall | episodes/s (all seeds) |"
    echo "|---|---|---|---|---|"
    cat "$out/paper.md"
} >"$table"
cat "$table"
exit $status
