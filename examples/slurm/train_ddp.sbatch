#!/usr/bin/env bash
# Data-parallel training on one node with 4 GPUs (nccl), or CPUs (gloo, --device cpu):
#   sbatch examples/slurm/train_ddp.sbatch /shared/cache /shared/runs/ddp
# --batch is the global batch, split over the processes; rank 0 writes the run folder.
# Interrupted, the same command with --resume continues from its checkpoint.
#SBATCH --job-name=rgb2cad-train
#SBATCH --nodes=1
#SBATCH --gres=gpu:4
#SBATCH --cpus-per-task=32
#SBATCH --time=12:00:00
set -euo pipefail

cache=${1:?cache folder}
run=${2:?run folder}
resume=()
[[ -f "$run/checkpoint.pt" ]] && resume=(--resume)
torchrun --standalone --nproc_per_node 4 -m rgb2cad train --cache "$cache" --out "$run" \
    --batch 16 --steps 3000 --workers 4 "${resume[@]}"
