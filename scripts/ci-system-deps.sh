#!/usr/bin/env bash
# System packages the tests use, from Debian (CI runs as root).  Each is
# optional for a developer: the tests that need one skip without it.
set -euo pipefail
packages=()
# (add Debian packages here, one per line, with the reason)
packages+=(gcc)                     # --arith fixed compiles the C kernel (the one integer implementation)
packages+=(gcc-arm-none-eabi)       # the Cortex-M4 build test of the exported C kernel
packages+=(binutils-arm-none-eabi)  # arm-none-eabi-nm/size for that test and the benchmark
packages+=(libnewlib-arm-none-eabi) # nano.specs and memcpy for the bare-metal QEMU harness image
packages+=(qemu-system-arm)         # runs the kernel on emulated Cortex-M4/M3 boards (mps2-an386/an385)
packages+=(clang)                   # tests/test_fixed_lint.py (-Weverything) and the UBSan test, which
                                    # reports an overflow that gcc's sanitizer misses
packages+=(libclang-rt-14-dev)      # clang's UBSan runtime (only recommended by clang-14 on Debian 12)
packages+=(cppcheck)                # tests/test_fixed_lint.py: the MISRA C:2012 addon
packages+=(iproute2)   # hil: `ip` sets up loopback multicast in a private netns (udp_multicast test)
# scripts/test-vcan.sh: a virtme-ng guest with vcan0 where this kernel has no CAN
packages+=(linux-image-amd64)   # the guest kernel, with the vcan and can-raw modules
packages+=(qemu-system-x86)     # runs the guest (TCG when KVM is not usable; with seabios)
packages+=(kmod)                # modprobe vcan in the guest; virtme-ng's module lookup
packages+=(busybox-static)      # virtme-ng's guest init tools
packages+=(can-utils)           # candump, cansend, canplayer in the vcan tests
if [ ${#packages[@]} -gt 0 ] && [ "$(id -u)" = 0 ]; then
    apt-get update -qq
    # INITRD=No: the kernel's own initramfs is not built (the guest boots on
    # virtme-ng's), which saves a minute on a fresh machine.
    DEBIAN_FRONTEND=noninteractive INITRD=No \
        apt-get install -y -qq --no-install-recommends "${packages[@]}"
fi
