#!/usr/bin/env bash
# tools/can-vm/mkinitrd.sh OUT.cpio[.gz|.zst|.lz4] --script GUEST_SCRIPT
#                [--bin HOSTPATH]... [--file HOSTPATH:GUESTPATH]...
#                [--vm-dir DIR] [--no-strip]
#
# Packs an initramfs for run-vm.sh: busybox, the CAN modules from setup.sh, the given files,
# and each --bin at /usr/local/bin/NAME. A static binary (what tests/can_vm.rs builds) goes in
# alone; a dynamically linked one gets the shared libraries ldd reports for it and the
# dynamic loader, so it runs in the guest unchanged too.
#
# The guest /init mounts proc, sys, devtmpfs, tmpfs on /dev/shm and /tmp, loads the modules,
# brings up vcan0 and vcan1, runs GUEST_SCRIPT with `sh` (cwd /, PATH has /usr/local/bin,
# RIG_OUT=/out), prints VM_TESTS_RC=<rc> and powers off. When run-vm.sh --extract attached
# an output disk, /init writes /out to it as a tar archive first.
#
#   --bin HOSTPATH            guest /usr/local/bin/$(basename HOSTPATH); debug info is stripped
#                             from the copy (the binaries shrink ~5x) unless --no-strip
#   --file HOSTPATH:GUESTPATH a file or a directory (copied recursively, links followed)
#   --vm-dir DIR              what setup.sh prepared (default $RIG_VM_DIR or target/vm)
# The compression follows OUT's extension; .cpio.lz4 costs the guest least (README.md here).
set -euo pipefail

REPO=$(cd "$(dirname "$0")/../.." && pwd)
VM_DIR=${RIG_VM_DIR:-$REPO/target/vm}
OUT=
SCRIPT=
STRIP=1
BINS=()
FILES=()

die() {
    echo "mkinitrd.sh: $*" >&2
    exit 2
}

while [ $# -gt 0 ]; do
    case "$1" in
        --bin) BINS+=("${2:?--bin needs a path}"); shift 2 ;;
        --file) FILES+=("${2:?--file needs HOSTPATH:GUESTPATH}"); shift 2 ;;
        --script) SCRIPT=${2:?--script needs a path}; shift 2 ;;
        --vm-dir) VM_DIR=${2:?--vm-dir needs a path}; shift 2 ;;
        --no-strip) STRIP=0; shift ;;
        -h | --help) awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0"; exit 0 ;;
        -*) die "unknown option $1" ;;
        *) [ -z "$OUT" ] || die "more than one output given ($OUT, $1)"; OUT=$1; shift ;;
    esac
done
[ -n "$OUT" ] || die "no OUT.cpio.gz given"
[ -n "$SCRIPT" ] || die "no --script given"
[ -f "$SCRIPT" ] || die "guest script $SCRIPT not found"
for f in vmlinux busybox modules/ORDER; do
    [ -e "$VM_DIR/$f" ] || die "$VM_DIR/$f is missing: run \`bash tools/can-vm/setup.sh ${VM_DIR#"$REPO"/}\` first"
done

case "$OUT" in
    *.cpio.gz) COMPRESS=(gzip -1 -n) ;;
    *.cpio.zst) COMPRESS=(zstd -q -3 --stdout) ;;
    # The kernel wants the legacy lz4 format; setup.sh unpacks an lz4 if the host has none.
    *.cpio.lz4) COMPRESS=("$(command -v lz4 || echo "$VM_DIR/lz4")" -q -l --stdout) ;;
    *.cpio) COMPRESS=(cat) ;;
    *) die "OUT must end in .cpio, .cpio.gz, .cpio.zst or .cpio.lz4" ;;
esac
command -v "${COMPRESS[0]}" >/dev/null || die "${COMPRESS[0]} is not installed (or run tools/can-vm/setup.sh)"

STAGE=$(mktemp -d "${TMPDIR:-/tmp}/rig-initrd.XXXXXX")
trap 'rm -rf "$STAGE"' EXIT
mkdir -p "$STAGE"/{bin,dev,proc,sys,tmp,out,root,etc,lib64,usr/local/bin,lib/modules/rig,rig}

cp "$VM_DIR/busybox" "$STAGE/bin/busybox"
ln -s busybox "$STAGE/bin/sh"
cp "$VM_DIR"/modules/*.ko "$VM_DIR/modules/ORDER" "$STAGE/lib/modules/rig/"
cp "$SCRIPT" "$STAGE/rig/tests.sh"
printf 'root:x:0:0:root:/root:/bin/sh\n' >"$STAGE/etc/passwd"
printf 'root:x:0:\n' >"$STAGE/etc/group"

# Copies HOST to GUEST inside the stage, following links, creating parent directories.
put() {
    local host=$1 guest=$2
    mkdir -p "$STAGE$(dirname "$guest")"
    if [ -d "$host" ]; then
        mkdir -p "$STAGE$guest"
        cp -rL "$host/." "$STAGE$guest/"
    else
        cp -L "$host" "$STAGE$guest"
    fi
}

# The libraries the dynamic loader resolves for BIN, one absolute path a line.
libs_of() {
    local bin=$1 out
    out=$(ldd "$bin" 2>&1) || {
        # ldd fails on static executables ("not a dynamic executable"): nothing to copy.
        case "$out" in *"not a dynamic executable"* | *"statically linked"*) return 0 ;; esac
        die "ldd $bin failed: $out"
    }
    if grep -q "not found" <<<"$out"; then
        die "ldd $bin: $(grep 'not found' <<<"$out" | tr -s ' \t' ' ')"
    fi
    # "libx.so.1 => /lib/x86_64-linux-gnu/libx.so.1 (0x...)" and "/lib64/ld-linux-x86-64.so.2 (0x...)"
    awk '$2 == "=>" && $3 ~ /^\// { print $3 } $1 ~ /^\// { print $1 }' <<<"$out"
}

for bin in "${BINS[@]}"; do
    [ -f "$bin" ] && [ -x "$bin" ] || die "--bin $bin is not an executable file"
    dest="$STAGE/usr/local/bin/$(basename "$bin")"
    if [ "$STRIP" = 1 ]; then
        strip --strip-debug -o "$dest" "$bin"
    else
        cp -L "$bin" "$dest"
    fi
    libs=$(libs_of "$bin") # not `< <(...)`: a failure there would not stop this script
    for lib in $libs; do
        [ -e "$STAGE$lib" ] || put "$lib" "$lib"
    done
done

for spec in "${FILES[@]}"; do
    host=${spec%%:*}
    guest=${spec#*:}
    [ "$host" != "$spec" ] && [ "${guest#/}" != "$guest" ] || die "--file $spec: want HOSTPATH:/GUEST/PATH"
    [ -e "$host" ] || die "--file $spec: $host does not exist"
    put "$host" "$guest"
done

cat >"$STAGE/init" <<'EOF'
#!/bin/busybox sh
# PID 1 of the rig's CAN test guest (written by tools/can-vm/mkinitrd.sh).
/bin/busybox --install -s /bin
export PATH=/usr/local/bin:/bin HOME=/root TMPDIR=/tmp RIG_OUT=/out
fail() {
    echo "VM_INIT_FAILED: $*"
    sync
    poweroff -f
}
mount -t proc proc /proc || fail "mount /proc"
mount -t sysfs sysfs /sys || fail "mount /sys"
mount -t devtmpfs devtmpfs /dev || fail "mount /dev"
mkdir -p /dev/shm /dev/pts
# iceoryx2 keeps its shared memory in /dev/shm and its sockets and locks under /tmp.
mount -t tmpfs -o mode=1777 shm /dev/shm || fail "mount /dev/shm"
mount -t tmpfs -o mode=1777 tmp /tmp || fail "mount /tmp"
echo "RIG_INIT_START uptime_s=$(cut -d' ' -f1 /proc/uptime)"
while read -r m; do
    insmod "/lib/modules/rig/$m" || fail "insmod $m"
done </lib/modules/rig/ORDER
ip link set lo up
for i in vcan0 vcan1; do
    ip link add dev "$i" type vcan || fail "ip link add $i type vcan"
    ip link set "$i" up || fail "ip link set $i up"
done
cd /
sh /rig/tests.sh
rc=$?
# run-vm.sh --extract attaches a raw disk; /out goes onto it as one tar archive.
if [ -b /dev/vda ]; then
    if tar -cf /dev/vda -C /out .; then
        echo "VM_EXTRACT_OK bytes=$(du -sk /out | cut -f1)k"
    else
        echo "VM_EXTRACT_FAILED (is --extract-mb big enough?)"
        [ "$rc" = 0 ] && rc=98
    fi
fi
sync
echo "VM_TESTS_RC=$rc uptime_s=$(cut -d' ' -f1 /proc/uptime)"
poweroff -f
EOF
chmod 755 "$STAGE/init" "$STAGE/rig/tests.sh"

OUT_ABS=$(cd "$(dirname "$OUT")" && pwd)/$(basename "$OUT")
(cd "$STAGE" && find . -mindepth 1 | LC_ALL=C sort | "$VM_DIR/busybox" cpio -o -H newc -R 0:0 2>/dev/null) |
    "${COMPRESS[@]}" >"$OUT_ABS.tmp"
mv "$OUT_ABS.tmp" "$OUT_ABS"
echo "mkinitrd.sh: $OUT ($(du -k "$OUT_ABS" | cut -f1) KiB; ${#BINS[@]} binaries)" >&2
