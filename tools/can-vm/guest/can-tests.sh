# The CAN tests that run inside the QEMU guest (busybox sh), started by the /init that
# vm/mkinitrd.sh writes: vcan0 and vcan1 are up, the --bin binaries are on PATH, and every
# file put in $RIG_OUT comes back to the host with `vm/run-vm.sh --extract DIR`.
# tests/can_vm.rs packs `rig`, `rig-vcan-check` and `rig-candump` (release builds), the
# repository's config/ at /rig/work/config, and the host's fonts (for plot.png).
#
# Report format, parsed by tests/can_vm.rs:
#   CHECK <name> ok | CHECK <name> FAIL <reason>     one line per check
#   BENCH_JSON <json>                                 a benchmark result
# The exit status is the number of failed steps; /init prints it as VM_TESTS_RC.
#
# The process-set runs (each `rig test ... --processes SET`, SET a variant of
# config/sets/offline-vcan.toml with extra arguments for rig-io and rig-can-peer) leave
# summary.json, recording.mcap, plot.png, logs/, io-stats.json and peer-stats.json in
# $RIG_OUT/<run>/; tests/can_vm.rs checks them on the host:
#   abs-stop       lockstep ABS stop, compared with the plant run
#   faults         lockstep ABS stop with scripted bus faults from the peer
#   realtime       1 s of the ABS stop on the wall clock at 1 kHz (benchmark)
#   stale-command  realtime; emulator and watchdog SIGSTOPped mid-run (the I/O's own
#                  fail-safe), with rig-candump logging SYNC, NMT and the RPDOs
#
# To add a test: append a step below, printing its own CHECK line(s), and add its check
# name to the expectations in tests/can_vm.rs.

failed=0
# step NAME COMMAND...: runs COMMAND, prints CHECK NAME ok|FAIL with the tail of its output.
step() {
    name=$1
    shift
    if out=$("$@" 2>&1); then
        echo "CHECK $name ok"
    else
        rc=$?
        echo "CHECK $name FAIL exit $rc: $(echo "$out" | tail -n 5 | tr '\n' ' ')"
        failed=$((failed + 1))
    fi
}

uptime_s() { cut -d' ' -f1 /proc/uptime; }

# with_args SET NAME 'ELEMENTS' > OUT: SET with the TOML array elements prepended to the
# args of process NAME (only within its [[process]] table).
with_args() {
    awk -v name="$2" -v extra="$3" '
        /^\[/ { current = "" }
        /^name *= *"/ { v = $0; sub(/^name *= *"/, "", v); sub(/".*/, "", v); current = v }
        current == name && /^args *= *\[/ { sub(/\[/, "[" extra ", ") }
        { print }
    ' "$1"
}

# prepare_set NAME IO_ARGS PEER_ARGS: writes the set variant for run NAME to
# /tmp/sets/NAME.toml, with both stats files going to $RIG_OUT/NAME. The ARGS are TOML array
# elements ('"--flag", "value"'). Variables are prefixed: sh has no locals, and step's
# $name must survive.
prepare_set() {
    ps_name=$1 ps_io=$2 ps_peer=$3
    ps_dir=$RIG_OUT/$ps_name
    mkdir -p "$ps_dir" /tmp/sets
    with_args config/sets/offline-vcan.toml io \
        "$ps_io, \"--stats-json\", \"$ps_dir/io-stats.json\"" >"/tmp/sets/$ps_name.io.toml"
    with_args "/tmp/sets/$ps_name.io.toml" can-peer \
        "${ps_peer:+$ps_peer, }\"--stats-json\", \"$ps_dir/peer-stats.json\"" >"/tmp/sets/$ps_name.toml"
}
# run_set NAME CLOCK SCENARIO IO_ARGS PEER_ARGS: runs that set into $RIG_OUT/NAME in the
# foreground; the exit status is rig's.
run_set() {
    rs_name=$1 rs_clock=$2 rs_scenario=$3
    prepare_set "$1" "$4" "$5"
    rig test "$rs_scenario" --clock "$rs_clock" --processes "/tmp/sets/$rs_name.toml" \
        --out "$RIG_OUT/$rs_name"
}

# The stats files are pretty-printed JSON; one line for BENCH_JSON.
one_line() { tr -d '\n' <"$1" | tr -s ' '; }

# The pid of the process of the set running SERVICE (rig starts every service as
# `rig __service rig-emulator ...`): one grep over all command lines, since forking per
# process costs the guest's one CPU enough to make the set miss its wall-clock deadlines.
# The first letter in brackets keeps grep from matching its own command line.
service_pid() {
    sp_rest=${1#?}
    sp=$(grep -l -- "[${1%"$sp_rest"}]$sp_rest" /proc/[0-9]*/cmdline 2>/dev/null | head -n 1)
    [ -n "$sp" ] || return 1
    sp=${sp#/proc/}
    echo "${sp%/cmdline}"
}

echo "guest: kernel $(uname -r), $(nproc) cpu(s), $(free -m | awk '/Mem:/ { print $2 }') MiB"

# 1. The socket path itself (prints its own CHECK vcan.* lines), and vcan1 as a second bus.
rig-vcan-check selftest --interface vcan0 --isolated-from vcan1 || failed=$((failed + 1))

# 2. What vcan carries under emulation; the result also goes to the host as a file.
frames=${RIG_VCAN_BENCH_FRAMES:-20000}
if json=$(rig-vcan-check bench --interface vcan0 --frames "$frames"); then
    echo "BENCH_JSON $json"
    echo "$json" >"$RIG_OUT/vcan-bench.json"
    echo "CHECK vcan.bench ok"
else
    echo "CHECK vcan.bench FAIL exit $?"
    failed=$((failed + 1))
fi

# The process set runs from a work directory with config/ (set, scenarios, rig.dbc).
cd /rig/work || { echo "CHECK can.workdir FAIL no /rig/work"; exit $((failed + 1)); }
# Quiet supervisors: the serial console is slow under TCG; the logs go to $RIG_OUT anyway.
export RUST_LOG=warn

# 3. The full set over vcan0 in lockstep: the ABS stop of the plant run, over CAN. rig-io's
#    window is its lockstep default, 1 s, given explicitly: no frame may be lost here.
t0=$(uptime_s)
step can.abs_stop run_set abs-stop lockstep config/scenarios/abs-stop.toml '"--window-us", "1000000"' ''
echo "guest: can.abs_stop took $(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { print b - a }') s"
[ -s "$RIG_OUT/abs-stop/io-stats.json" ] &&
    echo "BENCH_JSON {\"bench\": \"io_lockstep\", \"io\": $(one_line "$RIG_OUT/abs-stop/io-stats.json")}"

# 4. Scripted bus faults from the peer, in lockstep. The window is 250 ms rather than the
#    1 s default, so that each missing frame costs less; it is not 2 ms because under TCG a
#    frame that is on time can take 5-16 ms from SYNC (p99 and max measured here). Ticks are
#    chosen so that no two faults meet in a tick: the DAQ drops every 500th tick; an error
#    frame or an unknown id sent after tick K's frames is read in tick K+1; a wrong DLC or
#    an out-of-range value spoils tick K's DAQ TPDO2.
t0=$(uptime_s)
step can.faults run_set faults lockstep config/scenarios/abs-stop.toml \
    '"--window-us", "250000"' \
    '"--drop-daq-every", "500", "--error-frame-at-tick", "1234", "--error-frame-at-tick", "2345", "--unknown-id-at-tick", "1700", "--wrong-dlc-at-tick", "1800", "--out-of-range-at-tick", "2100"'
echo "guest: can.faults took $(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { print b - a }') s"

# 5. The wall clock at 1 kHz, for the benchmark: the first second of the ABS stop.
sed 's/^max_duration_s *=.*/max_duration_s = 1.0/' config/scenarios/abs-stop.toml >/tmp/abs-stop-1s.toml
t0=$(uptime_s)
run_set realtime realtime /tmp/abs-stop-1s.toml '"--window-us", "500"' '' \
    >"$RIG_OUT/realtime.out" 2>&1
rc=$?
echo "guest: can.realtime took $(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { print b - a }') s (rig exit $rc)"
# A benchmark, not a pass/fail run: exit 3 (a watchdog trip on a stalled guest) still
# measured something; anything else did not.
if { [ "$rc" = 0 ] || [ "$rc" = 3 ]; } && [ -s "$RIG_OUT/realtime/io-stats.json" ]; then
    echo "BENCH_JSON {\"bench\": \"io_realtime\", \"rig_exit\": $rc, \"io\": $(one_line "$RIG_OUT/realtime/io-stats.json")}"
    echo "CHECK can.realtime ok"
else
    echo "CHECK can.realtime FAIL rig exit $rc: $(tail -n 5 "$RIG_OUT/realtime.out" | tr '\n' ' ')"
    failed=$((failed + 1))
fi

# 6. A stale actuator command, on the wall clock: mid-run, the emulator and the watchdog are
#    stopped (SIGSTOP) for a second, so no command and no safety state comes; rig-io's own
#    fail-safe has to put the rig in its safe state and raise the e-stop on the bus.
#    rig-candump logs SYNC (080), NMT (000) and both RPDOs (201 drive, 203 valves).
stale_command() {
    dir=$RIG_OUT/stale-command
    sed 's/^max_duration_s *=.*/max_duration_s = 2.0/' config/scenarios/abs-stop.toml >/tmp/abs-stop-2s.toml
    # A 20 ms window: under TCG a frame can take milliseconds, and 20 ticks without one
    # would be the I/O's other fail-safe (feedback lost), not the one under test.
    prepare_set stale-command '"--window-us", "20000"' ''
    rig-candump vcan0 --out "$dir/candump.log" --id 080 --id 000 --id 201 --id 203 \
        >"$dir/candump.out" 2>&1 &
    dump=$!
    rig test /tmp/abs-stop-2s.toml --clock realtime --processes /tmp/sets/stale-command.toml \
        --out "$dir" >"$dir/rig.out" 2>&1 &
    rig_pid=$!
    # Into the braking phase (it starts at tick 500), then stop both. The tick is the
    # number of SYNCs in rig-candump's log (flushed every 100 ms); `rig ctl status` would
    # cost the guest's one CPU about a second per call and starve the set.
    syncs=0
    waited=0
    while [ "$syncs" -lt 700 ] && [ "$waited" -lt 600 ] && kill -0 "$rig_pid" 2>/dev/null; do
        sleep 0.2
        waited=$((waited + 1))
        syncs=$(grep -c ' 080#' "$dir/candump.log" 2>/dev/null)
        syncs=${syncs:-0}
    done
    emulator=$(service_pid rig-emulator) && watchdog=$(service_pid rig-watchdog) &&
        kill -0 "$rig_pid" 2>/dev/null || {
        echo "the run ended, or has no emulator or watchdog, before SYNC 700 (seen: $syncs)"
        kill "$dump"
        wait "$rig_pid"
        return 1
    }
    kill -STOP "$emulator" "$watchdog"
    echo "stopped emulator $emulator and watchdog $watchdog after SYNC $syncs in the log" |
        tee "$dir/stopped.txt"
    sleep 1
    kill -CONT "$emulator" "$watchdog"
    wait "$rig_pid"
    sc_rc=$?
    kill "$dump"
    wait "$dump"
    echo "rig exit $sc_rc"
    # 0: no trip; 3: the watchdog tripped once it ran again. Both completed the run.
    [ "$sc_rc" = 0 ] || [ "$sc_rc" = 3 ] || { tail -n 5 "$dir/rig.out"; return 1; }
}
# A realtime start under TCG can be slow enough for the watchdog's 100 ms heartbeat limit
# (seen once: the logger's beat 139 ms old at tick 1), which trips the run before the stop
# and leaves nothing to test. Then the run is repeated once, saying so; the first attempt's
# files stay in $RIG_OUT/stale-command.try1. A fail-safe that does not work fails both.
stale_command_once_more() {
    stale_command || return 1
    grep -q '"safe_state_cause": "stale_actuator_command"' "$RIG_OUT/stale-command/io-stats.json" &&
        return 0
    echo "stale-command: the safe state came from elsewhere ($(grep -o '"safe_state_cause": "[a-z_]*"' \
        "$RIG_OUT/stale-command/io-stats.json"); trip: $(tr -d '\n ' <"$RIG_OUT/stale-command/summary.json" |
        grep -o '"safety_trip":{[^}]*}')): ran it again" >/tmp/stale-command.retry
    mv "$RIG_OUT/stale-command" "$RIG_OUT/stale-command.try1"
    stale_command
}
t0=$(uptime_s)
step can.stale_command stale_command_once_more
[ -f /tmp/stale-command.retry ] && echo "guest: $(cat /tmp/stale-command.retry)"
echo "guest: can.stale_command took $(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { print b - a }') s"

exit "$failed"
