/* semihost.h - the few ARM semihosting calls the harness needs (BKPT 0xAB, Thumb).
 *
 * QEMU serves them with `-semihosting-config enable=on,target=native`: files are
 * opened relative to QEMU's working directory, text goes to QEMU's stdout.
 */
#ifndef SEMIHOST_H
#define SEMIHOST_H

#include <stdint.h>

enum {
    SYS_OPEN = 0x01,
    SYS_CLOSE = 0x02,
    SYS_WRITE0 = 0x04,
    SYS_WRITE = 0x05,
    SYS_READ = 0x06,
    SYS_GET_CMDLINE = 0x15,
    SYS_EXIT_EXTENDED = 0x20
};

enum { SEMIHOST_OPEN_RB = 1, SEMIHOST_OPEN_WB = 5 };  /* fopen modes "rb", "wb" */
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u

static inline int32_t semihost_call(int32_t op, const void *arg)
{
    register int32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile ("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static inline void semihost_write0(const char *text)
{
    (void)semihost_call(SYS_WRITE0, text);
}

/* A handle, or -1.  The name must be NUL-terminated; len excludes the NUL. */
static inline int32_t semihost_open(const char *name, uint32_t len, uint32_t mode)
{
    const uint32_t block[3] = {(uint32_t)(uintptr_t)name, mode, len};
    return semihost_call(SYS_OPEN, block);
}

static inline int32_t semihost_open_rb(const char *name, uint32_t len)
{
    return semihost_open(name, len, SEMIHOST_OPEN_RB);
}

/* Bytes actually read (SYS_READ itself returns the bytes NOT read). */
static inline uint32_t semihost_read(int32_t handle, void *buf, uint32_t len)
{
    const uint32_t block[3] = {(uint32_t)handle, (uint32_t)(uintptr_t)buf, len};
    return len - (uint32_t)semihost_call(SYS_READ, block);
}

/* Bytes actually written (SYS_WRITE itself returns the bytes NOT written). */
static inline uint32_t semihost_write(int32_t handle, const void *buf, uint32_t len)
{
    const uint32_t block[3] = {(uint32_t)handle, (uint32_t)(uintptr_t)buf, len};
    return len - (uint32_t)semihost_call(SYS_WRITE, block);
}

static inline void semihost_close(int32_t handle)
{
    const uint32_t block[1] = {(uint32_t)handle};
    (void)semihost_call(SYS_CLOSE, block);
}

/* The command line QEMU got through `-semihosting-config ...,arg=...`, NUL-terminated;
 * its length, or -1 when there is none. */
static inline int32_t semihost_cmdline(char *buf, uint32_t size)
{
    uint32_t block[2] = {(uint32_t)(uintptr_t)buf, size};
    return semihost_call(SYS_GET_CMDLINE, block) == 0 ? (int32_t)block[1] : -1;
}

/* Stop the emulator with this exit status.  The AArch32 SYS_EXIT only tells
 * success from failure; SYS_EXIT_EXTENDED with ADP_Stopped_ApplicationExit
 * hands QEMU the status itself. */
static inline void semihost_exit(int32_t status)
{
    const uint32_t block[2] = {ADP_STOPPED_APPLICATION_EXIT, (uint32_t)status};
    for (;;) {
        (void)semihost_call(SYS_EXIT_EXTENDED, block);
    }
}

#endif /* SEMIHOST_H */
