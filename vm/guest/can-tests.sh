# The CAN tests that run inside the QEMU guest (busybox sh), started by the /init that
# vm/mkinitrd.sh writes: vcan0 and vcan1 are up, the --bin binaries are on PATH, and every
# file put in $RIG_OUT comes back to the host with `vm/run-vm.sh --extract DIR`.
#
# Report format, parsed by tests/can_vm.rs:
#   CHECK <name> ok | CHECK <name> FAIL <reason>     one line per check
#   BENCH_JSON <json>                                 a benchmark result
# The exit status is the number of failed steps; /init prints it as VM_TESTS_RC.
#
# To add a test: append a step below, printing its own CHECK line(s), and add its binaries
# to GUEST_BINS and its check names to the expectations in tests/can_vm.rs.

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

# 3. The process set over CAN (rig-io + rig-can-peer under `rig test`) goes here once those
#    binaries exist, e.g.:
#    step io.abs_stop rig test /rig/abs-stop-can.toml --out "$RIG_OUT/abs-stop"

exit "$failed"
