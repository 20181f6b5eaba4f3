# The CAN tests that run inside the QEMU guest (busybox sh), started by the /init that
# tools/can-vm/mkinitrd.sh writes: vcan0 and vcan1 are up, the --bin binaries are on PATH,
# and every file put in $RIG_OUT comes back to the host with `run-vm.sh --extract DIR`.
# tests/can_vm packs static release builds of `rig`, every service binary that
# config/sets/offline-vcan.toml names (rig finds them beside itself), `rig-plot` (plot.png,
# in its built-in font), `rig-vcan-check` and `rig-candump`; and the repository's config/ at
# /rig/work/config.
#
# Report format, parsed by tests/can_vm:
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
#   stuck-drive    a drive that never leaves Switch On Disabled: refused before READY
# Every run starts with rig-io's drive bring-up and plate approach (peer-stats.json has the
# drive's states in order) and ends with its quick stop and disable.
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
        "$ps_io, $APPROACH, \"--stats-json\", \"$ps_dir/io-stats.json\"" >"/tmp/sets/$ps_name.io.toml"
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

# rig-io's plate approach before every run: 0.1 m/s rather than the rig's 0.02, so that its
# ~2000 cycles (rather than ~10000) fit the supervisor's 20 s wait for READY under TCG.
APPROACH='"--approach-speed-m-per-s", "0.1"'

# rig-io's window in the realtime runs (see step 5): as long as in lockstep.
REALTIME_WINDOW='"--window-us", "1000000"'

# The stats files are pretty-printed JSON; one line for BENCH_JSON.
one_line() { tr -d '\n' <"$1" | tr -s ' '; }

# The pid of the process of the set running SERVICE, e.g. rig-emulator (each service is its
# own executable, so its comm is its name): one grep over all comm files, since forking per
# process costs the guest's one CPU enough to make the set miss its wall-clock deadlines.
service_pid() {
    sp=$(grep -lx -- "$1" /proc/[0-9]*/comm 2>/dev/null | head -n 1)
    [ -n "$sp" ] || return 1
    sp=${sp#/proc/}
    echo "${sp%/comm}"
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

# 5. The wall clock at 1 kHz, for the benchmark: the first second of the ABS stop. rig-io's
#    window is 1 s, as in lockstep (REALTIME_WINDOW): vcan loses no frame, so the
#    window only bounds how long a tick waits for a late one, and tick 0 has no earlier value
#    to hold: a tick-0 frame that misses the window leaves the frame NaN, the watchdog trips
#    non_finite and the run ends at tick 1 with nothing measured. Seen with the default half
#    tick at host load 5, where tick 0's frames took 78 and 327 ms.
sed 's/^max_duration_s *=.*/max_duration_s = 1.0/' config/scenarios/abs-stop.toml >/tmp/abs-stop-1s.toml
t0=$(uptime_s)
run_set realtime realtime /tmp/abs-stop-1s.toml "$REALTIME_WINDOW" '' \
    >"$RIG_OUT/realtime.out" 2>&1
rc=$?
echo "guest: can.realtime took $(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { print b - a }') s (rig exit $rc)"
# A benchmark, not a pass/fail run: exit 3 (a watchdog trip on a stalled guest) still
# measured something, and so did exit 5 (the 1 s run ends before its stop, as meant);
# anything else did not.
if { [ "$rc" = 0 ] || [ "$rc" = 3 ] || [ "$rc" = 5 ]; } && [ -s "$RIG_OUT/realtime/io-stats.json" ]; then
    echo "BENCH_JSON {\"bench\": \"io_realtime\", \"rig_exit\": $rc, \"io\": $(one_line "$RIG_OUT/realtime/io-stats.json")}"
    echo "CHECK can.realtime ok"
else
    echo "CHECK can.realtime FAIL rig exit $rc: $(tail -n 5 "$RIG_OUT/realtime.out" | tr '\n' ' ')"
    failed=$((failed + 1))
fi

# 6. A stale actuator command, on the wall clock: once the braking phase is seen on the bus,
#    the emulator and the watchdog are stopped (SIGSTOP), so no command and no safety state
#    comes; rig-io's own fail-safe has to put the rig in its safe state and raise the e-stop
#    on the bus. They stay stopped until the e-stop is on the bus (or for at most
#    STALE_STALL_POLLS looks), so a slow guest gets as many ticks as it needs. rig-candump
#    logs SYNC (080), NMT (000) and both RPDOs (201 drive, 203 valves); the script follows
#    the run in that log: every start and stop comes from what the guest has reached, not
#    from a fixed tick or a fixed time.
STALE_START_POLLS=${RIG_STALE_START_POLLS:-600}
STALE_STALL_POLLS=${RIG_STALE_STALL_POLLS:-300}
# bus_state LOG: "SYNCS BRAKING_AT ESTOP_AT" from rig-candump's log: the SYNCs so far, and
# the SYNC count at the first valve RPDO in the braking phase and at the first one with the
# e-stop (0: none yet). The valve RPDO's first byte has EStop in bit 2 and DynoInertiaMode
# (set from the brake application on) in bit 3 (config/rig.dbc), so its second hex digit
# says both. One awk per look: forking costs the guest's one CPU.
bus_state() {
    [ -f "$1" ] || { echo "0 0 0"; return; }
    awk '/ 080#/ { s++ }
         / 203#.[89A-F]/ && !b { b = s }
         / 203#.[4-7C-F]/ && !e { e = s }
         END { print s + 0, b + 0, e + 0 }' "$1"
}
# Exit status 0: the fail-safe acted; 1: it did not, the run failed, or the run tested
# nothing (the rig was in its safe state before the stall, or the run ended before it;
# then $RIG_OUT/stale-command/void.txt says why). No second attempt: with the guest's clock
# counting its own instructions (run-vm.sh --icount) a busy host no longer trips the
# watchdog's 100 ms heartbeat limit at the realtime start, which is what the retry was for.
stale_command() {
    dir=$RIG_OUT/stale-command
    log=$dir/candump.log
    sed 's/^max_duration_s *=.*/max_duration_s = 2.0/' config/scenarios/abs-stop.toml >/tmp/abs-stop-2s.toml
    # The 1 s window: a frame later than the window would count as missing, and 20 ticks
    # without one would be the I/O's other fail-safe (feedback lost), not the one under test.
    prepare_set stale-command "$REALTIME_WINDOW" ''
    rig-candump vcan0 --out "$log" --id 080 --id 000 --id 201 --id 203 \
        >"$dir/candump.out" 2>&1 &
    dump=$!
    # The log exists once its socket and filters are set: from then on nothing is missed.
    n=0
    while [ ! -f "$log" ] && [ "$n" -lt 100 ] && kill -0 "$dump" 2>/dev/null; do
        sleep 0.1
        n=$((n + 1))
    done
    [ -f "$log" ] || { echo "rig-candump did not start: $(cat "$dir/candump.out")"; return 1; }
    rig test /tmp/abs-stop-2s.toml --clock realtime --processes /tmp/sets/stale-command.toml \
        --out "$dir" >"$dir/rig.out" 2>&1 &
    rig_pid=$!
    # Wait for the braking phase on the bus (it starts at tick 500), however long the set
    # takes to start and run there; `rig ctl status` would cost the guest's one CPU about a
    # second per call and starve the set.
    set -- 0 0 0
    n=0
    while [ "$2" = 0 ] && [ "$3" = 0 ] && [ "$n" -lt "$STALE_START_POLLS" ] &&
        kill -0 "$rig_pid" 2>/dev/null; do
        sleep 0.2
        n=$((n + 1))
        set -- $(bus_state "$log")
    done
    void=
    if [ "$3" != 0 ]; then
        void="the e-stop was on the bus from SYNC $3, before any stall"
    elif ! kill -0 "$rig_pid" 2>/dev/null; then
        void="the run ended after $1 SYNCs, before the braking phase"
    elif [ "$2" = 0 ]; then
        void="no braking phase on the bus after $n looks ($1 SYNCs)"
        kill "$rig_pid"
    elif ! emulator=$(service_pid rig-emulator) || ! watchdog=$(service_pid rig-watchdog); then
        echo "no rig-emulator or rig-watchdog process at SYNC $1"
        kill "$rig_pid"
        wait "$rig_pid"
        kill "$dump"
        return 1
    fi
    if [ -n "$void" ]; then
        # To its end (the next attempt needs the bus), so that its summary says what happened.
        wait "$rig_pid"
        sc_rc=$?
        kill "$dump"
        wait "$dump"
        trip=$(tr -d '\n ' 2>/dev/null <"$dir/summary.json" | grep -o '"safety_trip":{[^}]*}')
        echo "nothing tested: $void; rig exit $sc_rc; ${trip:-no safety trip}" |
            tee "$dir/void.txt"
        return 1
    fi
    kill -STOP "$emulator" "$watchdog"
    stopped_at=$1
    echo "stopped emulator $emulator and watchdog $watchdog at SYNC $stopped_at in the log \
(braking from SYNC $2)" | tee "$dir/stopped.txt"
    n=0
    while [ "$3" = 0 ] && [ "$n" -lt "$STALE_STALL_POLLS" ] && kill -0 "$rig_pid" 2>/dev/null; do
        sleep 0.2
        n=$((n + 1))
        set -- $(bus_state "$log")
    done
    kill -CONT "$emulator" "$watchdog" 2>/dev/null
    if [ "$3" != 0 ]; then
        echo "e-stop on the bus from SYNC $3 (SYNC $1 when seen; continued after $n looks)"
    else
        echo "no e-stop on the bus after $n looks (SYNC $1); continued"
    fi | tee -a "$dir/stopped.txt"
    estop_at=$3 syncs_then=$1
    wait "$rig_pid"
    sc_rc=$?
    kill "$dump"
    wait "$dump"
    echo "rig exit $sc_rc"
    if [ "$estop_at" = 0 ]; then
        echo "no e-stop on the bus while emulator and watchdog were stopped ($stopped_at to \
$syncs_then SYNCs): rig-io's fail-safe did not act"
        return 1
    fi
    # 0: no trip; 3: the watchdog tripped once it ran again; 5: the 2 s run ended before
    # its stop, as meant. All completed the run.
    [ "$sc_rc" = 0 ] || [ "$sc_rc" = 3 ] || [ "$sc_rc" = 5 ] || { tail -n 5 "$dir/rig.out"; return 1; }
    cause=$(grep -o '"safe_state_cause": *"[a-z_]*"' "$dir/io-stats.json")
    case "$cause" in *'"stale_actuator_command"') return 0 ;; esac
    # The fail-safe cannot act before 51 ticks after the stall; an e-stop sooner was a safe
    # state that came between the last look and the stop (a trip): nothing tested.
    if [ "$estop_at" -le $((stopped_at + 50)) ]; then
        echo "nothing tested: the safe state (${cause:-no cause}) came at SYNC $estop_at, too \
soon after the stall at SYNC $stopped_at to be the fail-safe's" | tee "$dir/void.txt"
        return 1
    fi
    echo "the safe state came from elsewhere: ${cause:-no safe_state_cause} in io-stats.json"
    return 1
}
t0=$(uptime_s)
step can.stale_command stale_command
echo "guest: can.stale_command took $(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { print b - a }') s"

# 7. A drive that never leaves Switch On Disabled (rig-can-peer --stuck-switch-on-disabled):
#    rig-io refuses at start-up, before READY, with exit 2 and the state named in its log;
#    the set does not start (rig exits 1: the I/O process died before it was ready).
stuck_drive() {
    run_set stuck-drive lockstep config/scenarios/abs-stop.toml \
        '"--drive-step-timeout-s", "1"' '"--stuck-switch-on-disabled"' \
        >"$RIG_OUT/stuck-drive.out" 2>&1
    sd_rc=$?
    [ "$sd_rc" != 0 ] || { echo "rig exit 0: the set ran with a drive that never got ready"; return 1; }
    grep -q "io exited before it was ready: exit status: 2" "$RIG_OUT/stuck-drive.out" ||
        { echo "rig exit $sd_rc: $(tail -n 3 "$RIG_OUT/stuck-drive.out")"; return 1; }
    grep -q "drive stayed in Switch On Disabled" "$RIG_OUT/stuck-drive/logs/io.log" ||
        { echo "no refusal naming the state: $(tail -n 3 "$RIG_OUT/stuck-drive/logs/io.log")"; return 1; }
}
t0=$(uptime_s)
step can.stuck_drive stuck_drive
echo "guest: can.stuck_drive took $(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { print b - a }') s"

exit "$failed"
