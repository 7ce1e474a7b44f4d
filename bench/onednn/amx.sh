#!/usr/bin/env bash
# The oneDNN learner's figures that only a CPU with bfloat16 kernels can give
# (docs/performance.md, "bfloat16 emulated where a CPU has no bfloat16 kernels"), in one
# sitting on such a machine (AMX or AVX512-BF16):
#   bench     `uga bench --torch --only learner,train`: the bfloat16 update against PyTorch's
#             autocast at batch 32 and 128, train_sps against PyTorch's training loop (with
#             where uga's loop spends its time: acting, environments, learning), IMPALA's
#             update in bfloat16 beside the Nature CNN's (`ratio_bf16`), each oneDNN
#             figure's shares of kernels, reorders and host glue (`share_*`), conv1
#             rearranged space-to-depth against direct (`conv1_rearranged_ms`: whether
#             `Conv1::for_compute` keeps bfloat16's rearranged), and the strided
#             convolutions folded against plain (`strided_folded_ms`: whether
#             `Forms::for_compute` keeps them folded); into OUT/bench.txt
#   quality   SpaceInvaders from scratch at the results page's settings in bfloat16 on the
#             CPU's kernels and in float32, the same oneDNN learner, seeds and steps; into
#             OUT/quality/{f32,bf16}, then `uga results OUT/quality` (OUT/quality/results)
# About 2.5 hours on 2 cores with the default seeds, the seven docs/performance.md compares
# (each run about 20 minutes, two at a time; on the AMD EPYC with AVX512-BF16 7-9 minutes,
# an hour for both sweeps).
# Running it again continues the sweeps where they stopped.
#
# Usage: bench/onednn/amx.sh OUT [--parts bench,quality] [--seeds 0-6] [--uga BINARY]
set -euo pipefail
cd "$(dirname "$0")/../.."
usage="usage: bench/onednn/amx.sh OUT [--parts bench,quality] [--seeds 0-6] [--uga BINARY]"
bad() { echo "$usage" >&2; exit 2; }
(($#)) && [[ $1 != -* ]] || bad
out=$1
shift
parts=bench,quality seeds=0-6 uga=target/release/uga
while (($#)); do
    (($# >= 2)) || bad
    case $1 in
    --parts) parts=$2 ;;
    --seeds) seeds=$2 ;;
    --uga) uga=$2 ;;
    *) bad ;;
    esac
    shift 2
done
for part in ${parts//,/ }; do
    [[ $part == bench || $part == quality ]] || { echo "--parts takes bench and quality, not '$part'" >&2; exit 2; }
done
# Emulation would give bfloat16's numbers at float32's kernels: not what this measures.
unset UGA_ONEDNN_BF16
found=$( (grep -o -E 'amx_tile|avx512_bf16' /proc/cpuinfo || true) | sort -u | tr '\n' ' ')
if [[ -z $found ]]; then
    echo "this CPU has neither amx_tile nor avx512_bf16 in /proc/cpuinfo: oneDNN has no bfloat16 kernels here (UGA_ONEDNN_BF16=emulate checks bfloat16's numbers instead)" >&2
    exit 2
fi
mkdir -p "$out"
echo "CPU: $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -1), ${found}, $(nproc) cores" | tee "$out/cpu.txt"

if [[ ,$parts, == *,bench,* ]]; then
    "$uga" bench --torch --only learner,train --iters 10 | tee "$out/bench.txt"
fi

if [[ ,$parts, == *,quality,* ]]; then
    for precision in f32 bf16; do
        "$uga" sweep curricula/scratch_space_invaders.toml --seeds "$seeds" \
            --set agent.batch_size=32 --set agent.update_every=4 \
            --set 'stage.*.budget={steps=80000}' \
            --set agent.learner=onednn --set "agent.precision=$precision" \
            --jobs 2 --out "$out/quality/$precision"
    done
    "$uga" results "$out/quality"
fi
