#!/usr/bin/env bash
# A sweep split over a SLURM job array; each task runs one shard, and a
# dependent job merges the shards' manifests:
#   jid=$(sbatch --parsable --array=0-7 scripts/cluster/sweep-slurm.sh scripts/sweep-example.toml)
#   sbatch --dependency=afterok:$jid --wrap "target/release/chdmesh cohort merge scripts/sweep-example.toml"
# Shards share the sweep's output folder (a shared file system) and the
# template cache; a re-submitted task resumes where its shard stopped.
#SBATCH --job-name=chdmesh-sweep
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=02:00:00
set -euo pipefail
config=${1:?usage: sbatch --array=0-N scripts/cluster/sweep-slurm.sh SWEEP.toml}
: "${SLURM_ARRAY_TASK_ID:?run as a job array (sbatch --array=...)}"
# Shards are 0-based; an array may start anywhere (--array=1-8).
shard=$(( SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN ))
count=${SLURM_ARRAY_TASK_COUNT:-$(( SLURM_ARRAY_TASK_MAX - SLURM_ARRAY_TASK_MIN + 1 ))}
exec "${CHDMESH:-target/release/chdmesh}" cohort "$config" --shard "$shard/$count" --threads "${SLURM_CPUS_PER_TASK:-0}"
