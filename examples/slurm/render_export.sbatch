#!/usr/bin/env bash
# Render and export a large catalogue as a Slurm job array: task i takes share i+1 of N
# (rgb2cad's shares are numbered 1..N, Slurm's array 0..N-1). Every task writes into the same
# cache folder and repository on a filesystem all nodes share; the shares are disjoint, and
# each share's index is folded into CACHE/index.json as it finishes (docs/scaling.md).
#
#   job=$(sbatch --parsable --array=0-31 examples/slurm/render_export.sbatch /shared/cad \
#         /shared/cache /shared/runs/default /shared/repository.h5)
#   # then, once all tasks are done: rebuild the index from the shares' (each share did so
#   # as it finished; this is for a share that was rerun by hand) and report failures:
#   sbatch --dependency=afterany:$job --wrap "rgb2cad merge /shared/cache"
#
# Without the last two arguments it renders only (train on the cache, then export with them).
# RENDER_ARGS adds render options (e.g. RENDER_ARGS="--rgbd-views 50 --size 224").
#
# A failed task costs only its share: run the array again (`sbatch --array=7`): finished
# shards and exported objects are skipped, half-written ones are redone.
#SBATCH --job-name=rgb2cad-render
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --time=04:00:00
#SBATCH --output=rgb2cad-%A_%a.log
set -euo pipefail

cad_dir=${1:?CAD folder}
cache=${2:?cache folder (shared filesystem)}
model=${3:-}
repository=${4:-}
share="$((SLURM_ARRAY_TASK_ID + 1))/${SLURM_ARRAY_TASK_COUNT}"

# Blender threads: each of the 2 workers gets half of the task's CPUs.
# shellcheck disable=SC2086  # RENDER_ARGS is a list of options
rgb2cad -q render --cad-dir "$cad_dir" --out "$cache" --shard "$share" --workers 2 \
    ${RENDER_ARGS:-}
if [[ -n "$model" && -n "$repository" ]]; then
    # The same share of the catalogue (the split depends only on the object ids and mesh
    # sizes), exported into one repository: each object a part of its own, folded in under
    # a lock.
    rgb2cad -q export --cache "$cache" --model "$model" --out "$repository" --shard "$share"
fi
