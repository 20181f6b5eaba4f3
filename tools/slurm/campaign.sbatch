#!/usr/bin/env bash
# tools/slurm/campaign.sbatch run DIR [RUN_ARGS...]
# tools/slurm/campaign.sbatch report DIR [REPORT_ARGS...]
#
# The Slurm jobs of a `rig campaign` planned into DIR (`rig campaign plan CAMPAIGN.toml --out DIR`):
#   run     one array task per shard: `rig campaign run DIR --shard I/N --jobs J`, I the task's
#           place in the array (from 1), N the array's size, J the runs at once (default: one
#           per 2 of the task's CPUs, at least 1);
#   report  the merge, as a job that depends on the array (afterany: it runs after every shard
#           ended, however): `rig campaign report DIR`, with REPORT_ARGS (e.g. --baseline).
# tools/slurm/submit-campaign submits both; by hand:
#   a=$(sbatch --parsable --array=1-4 --chdir=REPO --output=DIR/slurm/shard-%a.out \
#         tools/slurm/campaign.sbatch run DIR)
#   sbatch --dependency=afterany:${a%;*} --chdir=REPO --output=DIR/slurm/report.out \
#         tools/slurm/campaign.sbatch report DIR
#
# Environment (sbatch passes the submitter's on):
#   RIG          the rig executable (default: `rig` on PATH, else REPO/target/release/rig)
#   RIG_REPO     the rigstack checkout to run in, so that the campaign's config/ paths resolve
#                (default: the job's working directory, sbatch --chdir)
#   RIG_CAMPAIGN_JOBS  runs at once per shard (overrides the default above)
#
# The exit status is rig campaign's: 0 every run passed, 1 one failed (or, for report, was not
# run), 2 bad input.
#
# One task per shard. A lockstep run keeps one or two processes busy at a time (the book's
# docs/src/running-tests.md, "Lockstep speed"), so two CPUs a shard run one test at a time at full speed.
#SBATCH --job-name=rig-campaign
#SBATCH --ntasks=1
#SBATCH --nodes=1
#SBATCH --cpus-per-task=2
set -euo pipefail

die() {
    echo "campaign.sbatch: $*" >&2
    exit 2
}

[ $# -ge 2 ] || die "usage: campaign.sbatch run|report DIR [ARGS...]"
MODE=$1
DIR=$2
shift 2

if [ -n "${RIG_REPO:-}" ]; then
    cd -- "$RIG_REPO" || die "RIG_REPO=$RIG_REPO: no such directory"
fi
[ -d config ] ||
    die "$(pwd) is no rigstack checkout (no config/): submit with --chdir=REPO or set RIG_REPO"

if [ -n "${RIG:-}" ]; then
    rig=$RIG
elif command -v rig >/dev/null; then
    rig=rig
elif [ -x target/release/rig ]; then
    rig=$(pwd)/target/release/rig
else
    die "no rig: set RIG, put rig on PATH or build target/release/rig in $(pwd)"
fi

# The binaries are built before the submit: a rig under cargo would build them first, in every
# shard at once (services/supervisor/src/binaries.rs).
unset CARGO CARGO_MANIFEST_DIR

[ -f "$DIR/plan.json" ] || die "$DIR/plan.json is missing: run \`rig campaign plan CAMPAIGN.toml --out $DIR\` first"

echo "campaign.sbatch $MODE: job ${SLURM_JOB_ID:-none} on $(hostname -s), in $(pwd), rig $rig, $(date -u +%FT%TZ)"

case "$MODE" in
    run)
        [ -n "${SLURM_ARRAY_TASK_ID:-}" ] || die "run is an array task (sbatch --array=1-N)"
        first=${SLURM_ARRAY_TASK_MIN:?}
        last=${SLURM_ARRAY_TASK_MAX:?}
        count=${SLURM_ARRAY_TASK_COUNT:-$((last - first + 1))}
        # Shard I of N is every N-th run: the array must be a range without gaps or steps.
        [ "$count" -eq $((last - first + 1)) ] ||
            die "array $first-$last has $count tasks: give a range without steps (--array=1-N)"
        shard=$((SLURM_ARRAY_TASK_ID - first + 1))
        cpus=${SLURM_CPUS_PER_TASK:-2}
        jobs=${RIG_CAMPAIGN_JOBS:-$((cpus / 2 > 0 ? cpus / 2 : 1))}
        echo "shard $shard/$count, $jobs run(s) at once on $cpus CPU(s)"
        exec "$rig" campaign run "$DIR" --shard "$shard/$count" --jobs "$jobs" "$@"
        ;;
    report)
        exec "$rig" campaign report "$DIR" "$@"
        ;;
    *)
        die "unknown mode $MODE (run or report)"
        ;;
esac
