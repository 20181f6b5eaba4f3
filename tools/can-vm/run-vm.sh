#!/usr/bin/env bash
# tools/can-vm/run-vm.sh IMAGE.cpio[.gz] [--timeout S] [--mem MB] [--smp N] [--log FILE]
#              [--extract DIR] [--extract-mb MB] [--vm-dir DIR] [--append KERNEL_ARGS]
#              [--tcg-thread single|multi] [--cpu MODEL] [--icount SPEC|off]
#
# Boots the initramfs from mkinitrd.sh in QEMU (TCG, -M pc, the uncompressed vmlinux from
# setup.sh) with the serial console on stdout, also written to the log
# (default IMAGE.log). --extract DIR attaches an empty raw disk; the guest writes its /out to
# it as a tar archive, which is unpacked into DIR after power-off.
#
# Exit status:
#   0  the guest printed VM_TESTS_RC=0
#   1  the guest printed VM_TESTS_RC=<n>, n != 0: a guest test failed
#   2  bad command line or missing image
#   3  QEMU or the VM assets are missing, or QEMU could not start
#   4  the guest started but did not finish: kernel panic, /init failure, no VM_TESTS_RC
#   5  the timeout was hit
# Defaults: --timeout 300, --mem 1024, --smp 1, --cpu max, --extract-mb 64, --icount
# shift=0,sleep=on (README.md here: why; in short, the guest's clock counts its own
# instructions, 1 ns each, so a busy host slows the guest in wall time only).
set -uo pipefail

REPO=$(cd "$(dirname "$0")/../.." && pwd)
VM_DIR=${RIG_VM_DIR:-$REPO/target/vm}
IMAGE=
TIMEOUT_S=300
MEM_MB=1024
SMP=1
LOG=
EXTRACT=
EXTRACT_MB=64
APPEND=
TCG_THREAD=
CPU=max
ICOUNT_SPEC=shift=0,sleep=on

say() { echo "run-vm.sh: $*" >&2; }
usage_error() {
    say "$*"
    exit 2
}
need_num() { [[ "$2" =~ ^[0-9]+$ ]] || usage_error "$1 wants a whole number, got '$2'"; }

while [ $# -gt 0 ]; do
    case "$1" in
        --timeout) need_num "$1" "${2:-}"; TIMEOUT_S=$2; shift 2 ;;
        --mem) need_num "$1" "${2:-}"; MEM_MB=$2; shift 2 ;;
        --smp) need_num "$1" "${2:-}"; SMP=$2; shift 2 ;;
        --extract-mb) need_num "$1" "${2:-}"; EXTRACT_MB=$2; shift 2 ;;
        --log) LOG=${2:?--log needs a path}; shift 2 ;;
        --extract) EXTRACT=${2:?--extract needs a directory}; shift 2 ;;
        --vm-dir) VM_DIR=${2:?--vm-dir needs a path}; shift 2 ;;
        --append) APPEND=${2:?--append needs kernel arguments}; shift 2 ;;
        --cpu) CPU=${2:?--cpu needs a QEMU CPU model}; shift 2 ;;
        --icount) ICOUNT_SPEC=${2:?--icount needs a QEMU -icount spec or off}; shift 2 ;;
        --tcg-thread)
            case "${2:-}" in single | multi) TCG_THREAD=,thread=$2 ;; *) usage_error "--tcg-thread single|multi" ;; esac
            shift 2
            ;;
        -h | --help) awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0"; exit 0 ;;
        -*) usage_error "unknown option $1" ;;
        *) [ -z "$IMAGE" ] || usage_error "more than one image given"; IMAGE=$1; shift ;;
    esac
done
[ -n "$IMAGE" ] || usage_error "no IMAGE.cpio.gz given"
[ -f "$IMAGE" ] || usage_error "image $IMAGE not found"
LOG=${LOG:-$IMAGE.log}

FIX="run \`bash tools/can-vm/setup.sh target/vm\` (unpacks QEMU and the Debian kernel there)"
# The QEMU setup.sh unpacked (QEMU=... for another).
QEMU=${QEMU:-$VM_DIR/qemu/qemu-system-x86_64}
[ -x "$QEMU" ] || { say "QEMU could not start: $QEMU is missing; $FIX"; exit 3; }
[ -s "$VM_DIR/vmlinux" ] || { say "QEMU could not start: $VM_DIR/vmlinux is missing; $FIX"; exit 3; }

DISK=()
if [ -n "$EXTRACT" ]; then
    mkdir -p "$EXTRACT" || usage_error "cannot create $EXTRACT"
    OUT_IMG=$(mktemp "${TMPDIR:-/tmp}/rig-vm-out.XXXXXX")
    trap 'rm -f "$OUT_IMG"' EXIT
    truncate -s "${EXTRACT_MB}M" "$OUT_IMG"
    DISK=(-drive "file=$OUT_IMG,format=raw,if=virtio,cache=unsafe")
fi

QERR=$(mktemp "${TMPDIR:-/tmp}/rig-vm-qemu-err.XXXXXX")
trap 'rm -f "$QERR" ${OUT_IMG:+"$OUT_IMG"}' EXIT

ICOUNT=()
[ "$ICOUNT_SPEC" = off ] || ICOUNT=(-icount "$ICOUNT_SPEC")

# TCG, not KVM: this host's KVM (PVM) cannot run a stock Debian guest kernel. -M pc with
# the ELF vmlinux boots through PVH; microvm hangs without earlyprintk. -icount: while the
# vCPU runs, guest time advances by its instructions, not by the host's clock, so the time
# QEMU spends descheduled on a busy host, or translating code, is no guest time at all.
START_NS=$(date +%s%N)
timeout --kill-after=10 "$TIMEOUT_S" "$QEMU" -accel "tcg$TCG_THREAD" -M pc -cpu "$CPU" -m "$MEM_MB" -smp "$SMP" \
    -nodefaults -no-user-config -display none -serial stdio -no-reboot \
    -kernel "$VM_DIR/vmlinux" -initrd "$IMAGE" "${DISK[@]}" "${ICOUNT[@]}" \
    -append "console=ttyS0 panic=-1 quiet $APPEND" </dev/null 2>"$QERR" |
    tr -d '\r' | tee "$LOG"
STATUS=("${PIPESTATUS[@]}")
QEMU_RC=${STATUS[0]}
CONSOLE_BYTES=$(wc -c <"$LOG")
WALL_S=$(awk -v ns=$(($(date +%s%N) - START_NS)) 'BEGIN { printf "%.2f", ns / 1e9 }')

if [ -s "$QERR" ]; then
    sed 's/^/qemu: /' "$QERR" >&2
    sed 's/^/qemu: /' "$QERR" >>"$LOG"
fi

if [ "$QEMU_RC" = 124 ] || [ "$QEMU_RC" = 137 ]; then
    say "timeout: the guest did not power off within ${TIMEOUT_S}s (log: $LOG)"
    exit 5
fi

MARK=$(grep -a -o 'VM_TESTS_RC=[0-9]*' "$LOG" | tail -n1)
if [ -n "$MARK" ]; then
    GUEST_RC=${MARK#VM_TESTS_RC=}
    if [ -n "$EXTRACT" ]; then
        # The archive ends in zero blocks; the rest of the image is zeros too.
        tar -xf "$OUT_IMG" -C "$EXTRACT" || { say "could not unpack the guest's /out into $EXTRACT"; exit 4; }
    fi
    if [ "$GUEST_RC" = 0 ]; then
        say "guest tests passed (${WALL_S}s wall, -smp $SMP -m $MEM_MB, -icount $ICOUNT_SPEC)"
        exit 0
    fi
    say "guest tests FAILED: VM_TESTS_RC=$GUEST_RC (${WALL_S}s wall; log: $LOG)"
    exit 1
fi

if grep -a -q 'VM_INIT_FAILED' "$LOG"; then
    say "the guest's /init failed: $(grep -a 'VM_INIT_FAILED' "$LOG" | head -n1) (log: $LOG)"
    exit 4
fi
if [ "$QEMU_RC" != 0 ] && [ "$CONSOLE_BYTES" = 0 ]; then
    say "QEMU could not start (exit $QEMU_RC): $(head -c 500 "$QERR"); $FIX"
    exit 3
fi
if ! grep -a -q 'RIG_INIT_START' "$LOG"; then
    say "the kernel did not reach the guest's /init (QEMU exit $QEMU_RC, ${WALL_S}s; log: $LOG)"
    grep -a -i -m3 -E 'panic|error' "$LOG" >&2
    exit 4
fi
say "the guest stopped without printing VM_TESTS_RC (QEMU exit $QEMU_RC, ${WALL_S}s; log: $LOG)"
exit 4
