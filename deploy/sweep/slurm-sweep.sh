#!/bin/bash
# A sweep spread over a Slurm job array: each task runs one shard, a dependent job
# merges them. Submit from the repository's root after `cargo build --release -p tdcctl`:
#
#   jid=$(sbatch --parsable --array=1-16 deploy/sweep/slurm-sweep.sh)
#   sbatch --dependency=afterok:$jid --wrap \
#     "target/release/tdcctl sweep-merge --out out/sweep/all.csv out/sweep/shard-*.csv"
#
#SBATCH --job-name=tdc-sweep
#SBATCH --cpus-per-task=4
#SBATCH --time=01:00:00
set -euo pipefail
mkdir -p out/sweep
target/release/tdcctl sweep --preset faraman-at2 \
    --grid controller.law=tdc,tdcge \
    --grid controller.joint.0.k_ge_per_s=25,50,100,200,400 \
    --grid plant.friction.0.coulomb=9.55,19.1,22.9 \
    --jobs "${SLURM_CPUS_PER_TASK:-1}" \
    --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}" \
    --out "out/sweep/shard-${SLURM_ARRAY_TASK_ID}.csv"
