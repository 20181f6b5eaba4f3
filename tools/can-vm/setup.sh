#!/usr/bin/env bash
# tools/can-vm/setup.sh [DIR] [--refresh]
#
# Prepares everything the SocketCAN guest needs (see tools/can-vm/README.md):
#   - installs qemu-system-x86 and qemu-utils (and lz4 if missing) on the host (apt-get);
#   - downloads, without installing, the current Debian amd64 kernel (found through the
#     linux-image-amd64 meta package; the -cloud flavour has no CAN) and busybox-static;
#   - keeps only what the guest needs in DIR (default target/vm in the repository):
#       DIR/vmlinux            uncompressed kernel (boots ~2x faster than vmlinuz under TCG)
#       DIR/busybox            static busybox (guest userland; also packs the cpio on the host)
#       DIR/modules/*.ko       CAN + virtio-blk modules and their dependencies
#       DIR/modules/ORDER      those modules in load order (dependencies first)
#       DIR/KERNEL             the kernel package name and version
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

SUDO=
if [ "$(id -u)" != 0 ]; then
    if command -v sudo >/dev/null; then SUDO=sudo; else
        log "not root and no sudo: cannot apt-get install"
    fi
fi

apt_updated=0
apt_update_once() {
    if [ "$apt_updated" = 0 ]; then
        log "apt-get update"
        $SUDO apt-get update -qq
        apt_updated=1
    fi
}

# --- 1. QEMU on the host -------------------------------------------------------------
# Installing bookworm's qemu-system-x86 can remove a backports qemu-utils (qemu-img);
# naming qemu-utils in the same command keeps qemu-img installed.
if ! command -v qemu-system-x86_64 >/dev/null || ! command -v qemu-img >/dev/null; then
    apt_update_once
    # Pin both to qemu-system-x86's candidate: a preinstalled newer (backports) qemu-utils
    # "Breaks: qemu-system-common (<< 8)", so apt would refuse the pair otherwise.
    QV=$(apt-cache policy qemu-system-x86 | sed -n 's/^ *Candidate: *//p')
    if [ -z "$QV" ] || [ "$QV" = "(none)" ]; then
        log "apt has no candidate for qemu-system-x86"
        exit 1
    fi
    log "apt-get install qemu-system-x86=$QV qemu-utils=$QV"
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
        --allow-downgrades "qemu-system-x86=$QV" "qemu-utils=$QV" >&2
fi
command -v qemu-system-x86_64 >/dev/null || { log "qemu-system-x86_64 still missing"; exit 1; }
# mkinitrd.sh packs .cpio.lz4 images (what tests/can_vm.rs uses).
if ! command -v lz4 >/dev/null; then
    apt_update_once
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends lz4 >&2
fi

complete() {
    [ -s "$DIR/vmlinux" ] && [ -x "$DIR/busybox" ] && [ -s "$DIR/modules/ORDER" ] && [ -s "$DIR/KERNEL" ] || return 1
    local m
    while read -r m; do [ -s "$DIR/modules/$m" ] || return 1; done <"$DIR/modules/ORDER"
}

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

mkdir -p "$DIR"
DIR=$(cd "$DIR" && pwd)
WORK="$DIR/.work"
rm -rf "$WORK"
mkdir -p "$WORK/debs"
# _apt cannot write into root-only directories; the download falls back to root with a
# warning, which is harmless here.
download() {
    local out rc=0
    out=$(cd "$WORK/debs" && apt-get download -q "$KPKG" busybox-static 2>&1) || rc=$?
    printf '%s\n' "$out" | grep -v 'Download is performed unsandboxed' >&2 || true
    return "$rc"
}
download || { apt_update_once; download; }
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
