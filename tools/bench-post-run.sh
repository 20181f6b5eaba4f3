#!/usr/bin/env bash
# Usage: tools/bench-post-run.sh BIN_DIR OUT_DIR MINUTES...
#
# What a run costs after it ends, by its length: a lockstep
# velocity-mode-settle of each MINUTES simulated minutes (its max_duration_s
# raised), then each post-run step on its own, under /usr/bin/time -v:
#   run     `rig test` whole (the set, merge, summary and plot; the peak is
#           the largest process of the tree, the plot's child included)
#   merge   `rig-bench merge` of the run's recording as one part
#   plot    `rig-plot test` of the recording (its summary included)
# and prints a table: step, minutes, recording MB, max RSS MB, wall s.
# BIN_DIR holds the release binaries (rig, rig-plot, rig-bench and the
# services). Each run's files are deleted after it; check `df -h` first: a
# recording is ~8.3 MB per simulated minute.
set -euo pipefail
bin=$(cd "$1" && pwd)
out=$2
shift 2
mkdir -p "$out"
out=$(cd "$out" && pwd)
root=$(cd "$(dirname "$0")/.." && pwd)

# max RSS (MB) and wall time (s) of `/usr/bin/time -v` output in $1.
measure() {
    awk -F': ' '
        /Maximum resident set size/ { rss = $2 / 1024 }
        /Elapsed \(wall clock\)/ {
            n = split($2, p, ":"); s = 0
            for (i = 1; i <= n; i++) s = s * 60 + p[i]
            wall = s
        }
        END { printf "%8.1f %8.1f", rss, wall }' "$1"
}

printf "%-6s %8s %12s %8s %8s\n" step minutes recording_MB rss_MB wall_s
for minutes in "$@"; do
    dir="$out/m$minutes"
    rm -rf "$dir"
    mkdir -p "$dir"
    scenario="$dir/velocity-mode-settle.toml"
    sed "s/^max_duration_s = .*/max_duration_s = $((minutes * 60)).0/" \
        "$root/config/scenarios/velocity-mode-settle.toml" >"$scenario"
    # A private IPC namespace: other runs on the machine keep theirs.
    ipc="bpr$$_${minutes}_"
    (cd "$root" && /usr/bin/time -v "$bin/rig" test "$scenario" --out "$dir/run" \
        --ipc-prefix "$ipc" --ipc-root "/tmp/$ipc/" --ctl-socket "/tmp/$ipc.sock" \
        >"$dir/run.out" 2>"$dir/run.time") || true
    rm -rf "/tmp/$ipc" "/tmp/$ipc.sock" /dev/shm/"$ipc"*
    rec="$dir/run/recording.mcap"
    if [ ! -f "$rec" ]; then
        echo "no recording for $minutes min: see $dir/run.out and $dir/run.time" >&2
        exit 1
    fi
    mb=$(du -m "$rec" | cut -f1)
    printf "%-6s %8s %12s %s\n" run "$minutes" "$mb" "$(measure "$dir/run.time")"
    # A rig-bench from before `rig-bench merge` has no merge step.
    if /usr/bin/time -v "$bin/rig-bench" merge "$rec" --out "$dir/merged.mcap" \
        >/dev/null 2>"$dir/merge.time"; then
        printf "%-6s %8s %12s %s\n" merge "$minutes" "$mb" "$(measure "$dir/merge.time")"
    else
        printf "%-6s %8s %12s %8s %8s\n" merge "$minutes" "$mb" n/a n/a
    fi
    rm -f "$dir/merged.mcap"
    (cd "$root" && /usr/bin/time -v "$bin/rig-plot" test "$rec" --scenario "$scenario" \
        --config config/rig.toml --out "$dir/plot.png" >/dev/null 2>"$dir/plot.time")
    printf "%-6s %8s %12s %s\n" plot "$minutes" "$mb" "$(measure "$dir/plot.time")"
    rm -f "$rec"
done
