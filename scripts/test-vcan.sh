#!/usr/bin/env bash
# The tests marked `vcan` on a real SocketCAN vcan0.  Usage: scripts/test-vcan.sh [pytest args]
#
# Where vcan0 exists, or can be created here (root and the vcan module), they
# run on this machine.  Elsewhere (a kernel without CAN) they run in a
# throw-away virtme-ng guest: a Debian kernel with vcan, this machine's
# userspace read-only over 9p, TCG emulation (no KVM needed).  The guest
# needs the Debian packages of scripts/ci-system-deps.sh (linux-image-amd64,
# qemu-system-x86, kmod, iproute2, busybox-static, can-utils); virtme-ng goes
# into .venv-vng/.  The exit code is pytest's (2 if the set-up failed).
#   PPAFTC_VCAN_KERNEL=/boot/vmlinuz-X  guest kernel (default: the newest in /boot)
#   PPAFTC_VCAN_KVM=1                   use KVM in the guest (default: TCG)
#   PPAFTC_VCAN_GUEST=1                 use the guest even where vcan0 could be made here
set -euo pipefail
cd "$(dirname "$0")/.."
VIRTME_NG_VERSION=1.42
export PPAFTC_VCAN_REQUIRED=1          # tests/conftest.py: no vcan0 is a failure, not a skip
export PYTHONDONTWRITEBYTECODE=1

PYTEST=(-m pytest -m vcan -p no:cacheprovider tests/test_vcan.py)

# vcan0 as the README sets it up: the module, the link, MTU 72 (CAN FD: the
# authenticated frames are FD) and up, in the README's three commands.
make_vcan() {
    modprobe vcan && ip link add dev vcan0 type vcan && ip link set vcan0 mtu 72 up
}

vcan_ready() {     # up (IFF_UP) with MTU 72
    [ "$(cat /sys/class/net/vcan0/mtu)" = 72 ] && [ $(($(cat /sys/class/net/vcan0/flags) & 1)) = 1 ]
}

# vcan0 here, up with MTU 72, if it is or can be made so (root: the vcan module).
have_vcan() {
    if [ ! -e /sys/class/net/vcan0 ]; then
        [ "$(id -u)" = 0 ] && make_vcan >/dev/null 2>&1 || return 1
    fi
    vcan_ready && return 0
    # an MTU changes only while the link is down
    [ "$(id -u)" = 0 ] && ip link set vcan0 down && ip link set vcan0 mtu 72 up && return 0
    echo "test-vcan: vcan0 is down or has MTU $(cat /sys/class/net/vcan0/mtu) (CAN FD needs 72):" \
         "sudo ip link set vcan0 down && sudo ip link set vcan0 mtu 72 up" >&2
    exit 2
}

if [ "${PPAFTC_VCAN_INSIDE:-}" = 1 ]; then
    # In the guest: the filesystem is read-only but /tmp, and the rc goes to the host.
    rc_file=$PPAFTC_VCAN_INSIDE_RC
    export MPLCONFIGDIR=${PPAFTC_VCAN_INSIDE_MPL:-/tmp/mpl} HOME=/tmp
    make_vcan || { echo "test-vcan: cannot create vcan0 in the guest" >&2; echo 2 > "$rc_file"; exit 2; }
    # virtme-ng mounts the host's root over 9p without a cache: every stat and
    # open of an import goes to the host, emulated.  The same root, exported
    # a second time (ppaftcroot), mounted with cache=loose and bound over the
    # work tree and the venv's Python, makes each process start 2-3 times
    # faster.  Nothing changes on the host while the tests run.
    if mkdir -p /tmp/ppaftc-root && mount -t 9p -o \
            trans=virtio,version=9p2000.L,msize=524288,cache=loose,ro,access=any \
            ppaftcroot /tmp/ppaftc-root 2>/dev/null; then
        for dir in "$PWD" "$PPAFTC_VCAN_INSIDE_PYTHON"; do
            mount --bind "/tmp/ppaftc-root$dir" "$dir"
        done
        cd "$PWD"
    else
        echo "test-vcan: no cached 9p mount in the guest; going on without" >&2
    fi
    echo "test-vcan: vcan0 is up in the guest, $(cut -d' ' -f1 /proc/uptime) s after its kernel started" >&2
    set +e
    .venv/bin/python "${PYTEST[@]}" "$@"
    echo $? > "$rc_file"
    exit 0
fi

scripts/setup-venv.sh
if [ "${PPAFTC_VCAN_GUEST:-}" != 1 ] && have_vcan; then
    exec .venv/bin/python "${PYTEST[@]}" "$@"
fi

# --- the guest ----------------------------------------------------------------
kernel=${PPAFTC_VCAN_KERNEL:-$(ls -1v /boot/vmlinuz-* 2>/dev/null | tail -n 1)}
for need in "$kernel" /usr/bin/qemu-system-x86_64 /usr/bin/candump; do
    if [ -z "$need" ] || [ ! -e "$need" ]; then
        echo "test-vcan: no vcan0 here and ${need:-no kernel in /boot} is missing for the guest;" \
             "run scripts/ci-system-deps.sh as root" >&2
        exit 2
    fi
done
if ! .venv-vng/bin/vng --version 2>/dev/null | grep -q " $VIRTME_NG_VERSION\$"; then
    python3 -m venv .venv-vng
    .venv-vng/bin/python -m pip install --quiet "virtme-ng==$VIRTME_NG_VERSION"
fi
# The project's bytecode, compiled here once: the guest's filesystem is
# read-only, and every Python process there would compile the sources again
# (slowly, under emulation).  The installed packages have theirs from pip.
.venv/bin/python -m compileall -q -j0 hil ppaftc_discrete firmware_model tests >/dev/null
kvm=(--disable-kvm)
[ "${PPAFTC_VCAN_KVM:-}" = 1 ] && kvm=()
rw=$(mktemp -d "${TMPDIR:-/tmp}/ppaftc-vcan.XXXXXX")
trap 'rm -rf "$rw"' EXIT
echo 2 > "$rw/rc"                      # what remains if the guest never reports
# matplotlib's font cache, built here so that the guest does not build it,
# slowly (a copy of the host's cache was not enough: a fresh machine has none)
mkdir -p "$rw/mpl"
MPLCONFIGDIR="$rw/mpl" .venv/bin/python -c 'import matplotlib.font_manager'
printf -v args ' %q' "$@"
start=$SECONDS
# vng --exec runs through sh; QEMU truncates a file its stdout is redirected
# into, so the output is piped.
python_prefix=$(.venv/bin/python -c 'import sys; print(sys.base_prefix)')
PATH="$PWD/.venv-vng/bin:$PATH" vng --run "$kernel" "${kvm[@]}" --cpus 2 --memory 2G \
    --rwdir="$rw" --cwd "$PWD" \
    --qemu-opts="-fsdev local,id=ppaftcfs,path=/,security_model=none,readonly=on,multidevs=remap \
                 -device virtio-9p-pci,fsdev=ppaftcfs,mount_tag=ppaftcroot" \
    --exec "PPAFTC_VCAN_INSIDE=1 PPAFTC_VCAN_INSIDE_RC=$rw/rc PPAFTC_VCAN_INSIDE_MPL=$rw/mpl \
            PPAFTC_VCAN_INSIDE_PYTHON=$python_prefix bash scripts/test-vcan.sh$args" \
    2>&1 | cat
rc=$(cat "$rw/rc")
echo "test-vcan: the guest ran for $((SECONDS - start)) s (exit code $rc)" >&2
exit "$rc"
