#!/usr/bin/env bash
# tools/can-vm/setup.sh [DIR] [--refresh]
#
# Prepares everything the SocketCAN guest needs (see tools/can-vm/README.md), installing
# nothing on the host and needing no root: every package is downloaded (apt-get download)
# and unpacked into DIR (default target/vm in the repository):
#   DIR/qemu/qemu-system-x86_64   QEMU, its firmware, its TCG module and the libraries it
#                          links that a machine of this kind lacks, behind a wrapper
#   DIR/vmlinux            uncompressed Debian amd64 kernel (found through the
#                          linux-image-amd64 meta package; the -cloud flavour has no CAN;
#                          boots ~2x faster than vmlinuz under TCG)
#   DIR/busybox            static busybox (guest userland; also packs the cpio on the host)
#   DIR/modules/*.ko       CAN + virtio-blk modules and their dependencies
#   DIR/modules/ORDER      those modules in load order (dependencies first)
#   DIR/lz4                lz4, if the host has none (mkinitrd.sh packs .cpio.lz4 images)
#   DIR/KERNEL             the kernel package name and version
#
# Idempotent: when DIR is complete it only checks that QEMU is installed and exits.
# --refresh downloads the current kernel again even when DIR is complete.
set -euo pipefail

REPO=$(cd "$(dirname "$0")/../.." && pwd)
DIR=$REPO/target/vm
REFRESH=0
for arg in "$@"; do
    case "$arg" in
        --refresh) REFRESH=1 ;;
        -h | --help)
            awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0"
            exit 0
            ;;
        -*)
            echo "setup.sh: unknown option $arg" >&2
            exit 2
            ;;
        *) DIR=$arg ;;
    esac
done

# Modules the guest loads; their dependencies are added from each module's .modinfo.
# virtio_blk (+ virtio_pci) carries files out of the guest on a raw disk (run-vm.sh --extract).
WANTED_MODULES="can-dev can can-raw can-bcm vcan vxcan virtio_pci virtio_blk"

log() { echo "setup.sh: $*" >&2; }

# Without root apt-get cannot refresh its package lists; the lists a machine comes with
# serve, unless a download finds them out of date.
apt_updated=0
apt_update_once() {
    if [ "$apt_updated" = 0 ] && [ "$(id -u)" = 0 ]; then
        log "apt-get update"
        apt-get update -qq
        apt_updated=1
    fi
}

# Downloads packages into $1 (a directory), refreshing the lists once if that fails.
download() {
    local into=$1 out rc=0
    shift
    mkdir -p "$into"
    # _apt cannot write into root-only directories; the download falls back to root with
    # a warning, which is harmless here.
    out=$(cd "$into" && apt-get download -q "$@" 2>&1) || rc=$?
    printf '%s\n' "$out" | grep -v 'Download is performed unsandboxed' >&2 || true
    if [ "$rc" != 0 ] && [ "$apt_updated" = 0 ] && [ "$(id -u)" = 0 ]; then
        apt_update_once
        download "$into" "$@"
        return
    fi
    return "$rc"
}

# --- 1. QEMU, unpacked --------------------------------------------------------------
# bookworm's qemu-system-x86 7.2 and what it needs that a machine of this kind lacks: its
# firmware (qemu-system-data: pvh.bin, linuxboot; seabios), its TCG accelerator module
# (qemu-system-common), and the libraries the emulator links that are not in the base
# system. The wrapper checks at the end that nothing the emulator links is missing.
QEMU_PKGS="qemu-system-x86 qemu-system-common qemu-system-data seabios
    libcapstone4 libdaxctl1 libfdt1 libibverbs1 libndctl6 libnl-3-200 libnl-route-3-200 libpmem1
    librdmacm1 libslirp0 libvdeplug2"
qemu_ready() { [ -x "$1/qemu/qemu-system-x86_64" ] && "$1/qemu/qemu-system-x86_64" --version >/dev/null 2>&1; }
unpack_qemu() {
    local dir=$1 work=$1/.qemu-work
    rm -rf "$work" "$dir/qemu"
    # shellcheck disable=SC2086 # a word list
    download "$work/debs" $QEMU_PKGS
    mkdir -p "$dir/qemu/root"
    for deb in "$work"/debs/*.deb; do dpkg-deb -x "$deb" "$dir/qemu/root"; done
    cat >"$dir/qemu/qemu-system-x86_64" <<'WRAPPER'
#!/bin/sh
# QEMU as tools/can-vm/setup.sh unpacked it: its libraries, TCG module and firmware from here.
here=$(dirname "$(readlink -f "$0")")/root
LD_LIBRARY_PATH="$here/usr/lib/x86_64-linux-gnu:$here/lib/x86_64-linux-gnu${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
QEMU_MODULE_DIR="$here/usr/lib/x86_64-linux-gnu/qemu"
export LD_LIBRARY_PATH QEMU_MODULE_DIR
exec "$here/usr/bin/qemu-system-x86_64" -L "$here/usr/share/qemu" -L "$here/usr/share/seabios" "$@"
WRAPPER
    chmod +x "$dir/qemu/qemu-system-x86_64"
    local missing
    missing=$(LD_LIBRARY_PATH="$dir/qemu/root/usr/lib/x86_64-linux-gnu:$dir/qemu/root/lib/x86_64-linux-gnu" \
        ldd "$dir/qemu/root/usr/bin/qemu-system-x86_64" | sed -n 's/^\s*\(\S*\) => not found/\1/p' | tr '\n' ' ')
    [ -z "$missing" ] || { log "QEMU links libraries neither the host nor the packages have: $missing"; exit 1; }
    qemu_ready "$dir" || { log "the unpacked QEMU does not run: $("$dir/qemu/qemu-system-x86_64" --version 2>&1 | tail -n1)"; exit 1; }
    rm -rf "$work"
    log "QEMU unpacked: $("$dir/qemu/qemu-system-x86_64" --version | head -n1)"
}

# lz4 for mkinitrd.sh, unpacked beside QEMU when the host has none.
lz4_ready() { command -v lz4 >/dev/null || [ -x "$1/lz4" ]; }
unpack_lz4() {
    local dir=$1 work=$1/.lz4-work
    rm -rf "$work"
    download "$work/debs" lz4
    dpkg-deb -x "$work"/debs/lz4_*.deb "$work/root"
    cp "$work/root/usr/bin/lz4" "$dir/lz4"
    rm -rf "$work"
}

complete() {
    [ -s "$DIR/vmlinux" ] && [ -x "$DIR/busybox" ] && [ -s "$DIR/modules/ORDER" ] && [ -s "$DIR/KERNEL" ] || return 1
    local m
    while read -r m; do [ -s "$DIR/modules/$m" ] || return 1; done <"$DIR/modules/ORDER"
}

mkdir -p "$DIR"
DIR=$(cd "$DIR" && pwd)
if [ "$REFRESH" = 1 ] || ! qemu_ready "$DIR"; then unpack_qemu "$DIR"; fi
lz4_ready "$DIR" || unpack_lz4 "$DIR"
if [ "$REFRESH" = 0 ] && complete; then
    log "$DIR is complete ($(cat "$DIR/KERNEL")); nothing to do"
    exit 0
fi

# --- 2. kernel and busybox packages, downloaded only -----------------------------------
kernel_pkg() {
    # e.g. "Depends: linux-image-6.1.0-58-amd64 (= 6.1.194-1)" -> linux-image-6.1.0-58-amd64
    apt-cache show --no-all-versions linux-image-amd64 2>/dev/null |
        sed -n 's/^Depends: *\(linux-image-[0-9][^ ,]*-amd64\).*/\1/p' | head -n1
}
KPKG=$(kernel_pkg || true)
if [ -z "$KPKG" ]; then
    apt_update_once
    KPKG=$(kernel_pkg || true)
fi
[ -n "$KPKG" ] || { log "cannot resolve linux-image-amd64 to a kernel package"; exit 1; }
ABI=${KPKG#linux-image-}
log "kernel package $KPKG"

WORK="$DIR/.work"
rm -rf "$WORK"
download "$WORK/debs" "$KPKG" busybox-static
dpkg-deb -x "$WORK"/debs/linux-image-*.deb "$WORK/kernel"
dpkg-deb -x "$WORK"/debs/busybox-static_*.deb "$WORK/busybox"
KVER=$(dpkg-deb -f "$WORK"/debs/linux-image-*.deb Version)

# --- 3. vmlinux, modules, busybox into DIR ---------------------------------------------
STAGE="$WORK/stage"
mkdir -p "$STAGE/modules"
python3 - "$WORK/kernel/boot/vmlinuz-$ABI" "$STAGE/vmlinux" <<'EOF'
# A bzImage carries the kernel as an xz stream after its setup code; the stream decodes
# to the ELF vmlinux, which QEMU boots directly through PVH.
import lzma, sys
data = open(sys.argv[1], "rb").read()
start = data.find(b"\xfd7zXZ\x00")
if start < 0:
    sys.exit("no xz payload in " + sys.argv[1])
dec = lzma.LZMADecompressor(format=lzma.FORMAT_XZ)
elf = dec.decompress(data[start:])
if not elf.startswith(b"\x7fELF"):
    sys.exit("xz payload is not an ELF image")
open(sys.argv[2], "wb").write(elf)
EOF

python3 - "$WORK/kernel/lib/modules/$ABI" "$STAGE/modules" $WANTED_MODULES <<'EOF'
# The kernel package ships no modules.dep (depmod runs at install time), so read each
# module's own "depends=" from its .modinfo, which is what depmod uses.
import os, re, shutil, sys
root, out, wanted = sys.argv[1], sys.argv[2], sys.argv[3:]
norm = lambda n: n.replace("-", "_")
paths = {}
for d, _, files in os.walk(root):
    for f in files:
        if f.endswith(".ko"):
            paths[norm(f[:-3])] = os.path.join(d, f)
        elif ".ko." in f:
            sys.exit(f"compressed module {f}: busybox insmod cannot load it")
def deps(name):
    blob = open(paths[name], "rb").read()
    m = re.search(rb"\0depends=([^\0]*)\0", blob)
    return [norm(x) for x in m.group(1).decode().split(",") if x] if m else []
order, seen = [], set()
def visit(name):
    if name in seen:
        return
    if name not in paths:
        sys.exit(f"module {name} not found under {root} (built in? check config)")
    seen.add(name)
    for d in deps(name):
        visit(d)
    order.append(name)
for w in wanted:
    visit(norm(w))
with open(os.path.join(out, "ORDER"), "w") as f:
    for n in order:
        base = os.path.basename(paths[n])
        shutil.copy(paths[n], os.path.join(out, base))
        f.write(base + "\n")
print("modules:", " ".join(order), file=sys.stderr)
EOF

cp "$WORK/busybox/bin/busybox" "$STAGE/busybox"
echo "$KPKG $KVER" >"$STAGE/KERNEL"

rm -rf "$DIR/modules"
mv "$STAGE/modules" "$DIR/modules"
mv "$STAGE/vmlinux" "$STAGE/busybox" "$DIR/"
mv "$STAGE/KERNEL" "$DIR/KERNEL" # last: its presence marks DIR complete
rm -rf "$WORK"
log "ready: $DIR ($(cat "$DIR/KERNEL"), vmlinux $(du -m "$DIR/vmlinux" | cut -f1) MB)"
