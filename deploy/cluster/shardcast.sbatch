#!/bin/bash
# A Slurm batch job: 1 master task and N worker tasks (one per GPU) of one MPI job, launched by
# srun with PMI (MPICH's default PMI-2 under Slurm), MPMD through --multi-prog.
#   sbatch --ntasks=5 --gpus-per-task=1 deploy/cluster/shardcast.sbatch SCENE.ply
#SBATCH --job-name=shardcast
#SBATCH --ntasks=5
#SBATCH --time=00:30:00
set -euo pipefail
scene="${1:?usage: sbatch shardcast.sbatch SCENE.ply [server flags...]}"
shift
root="${SHARDCAST_ROOT:-$PWD}"
out="${SHARDCAST_OUT:-$root/frames-$SLURM_JOB_ID}"
workers=$((SLURM_NTASKS - 1))
layout="$(mktemp)"
trap 'rm -f "$layout"' EXIT
{
  echo "0 $root/build/server/shardcast-server --batch $scene --orbit --out $out $*"
  echo "1-$workers $root/build/worker/shardcast-worker"
} > "$layout"
# Each worker prefers a hardware EGL device; with --gpus-per-task Slurm shows each task only its
# own GPU. SHARDCAST_EGL_DEVICE=K overrides the choice.
# --kill-on-bad-exit=0 and --no-kill keep the step going when a worker task or its node dies:
# the master drops it and re-plans the cells over the others (README, "What survives failures").
# Untested here (no Slurm on the development machine): the failover tests run under hydra.
srun --mpi=pmi2 --kill-on-bad-exit=0 --no-kill --multi-prog "$layout"
