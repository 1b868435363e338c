/* pil.c - the exported kernel as the controller of a processor-in-the-loop run.
 *
 * Command line (QEMU: -semihosting-config enable=on,target=native,arg=pil,arg=IN,arg=OUT,arg=SHIFT):
 *   IN     the file (a FIFO) the requests come from
 *   OUT    the file (a FIFO) the replies go to
 *   SHIFT  the -icount shift QEMU runs with: every step's instructions are counted (icount.h)
 *
 * A bridge on the host (firmware_model/pil.py) writes requests and reads the
 * replies; the image keeps the controller state, as the firmware on a board
 * would.  All words are little-endian int32:
 *
 *   hello    once, when both files are open: PIL_MAGIC, PIL_VERSION, input,
 *            output and state words of this kernel, instructions counted for
 *            ICOUNT_CALIBRATION_NOPS NOPs
 *   request  op, then the inputs y, yd, dyd, ddyd (ignored by PIL_INIT)
 *   reply    op, instructions of the step (0 for PIL_INIT), output v, state after it
 *
 * PIL_INIT runs ppaftc_init, PIL_STEP one ppaftc_step.  The image ends with
 * HARNESS_EXIT_MATCH when IN reaches its end (the bridge closed it), and with
 * HARNESS_EXIT_BAD_INPUT on a bad command line, request or file.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "console.h"
#include "harness.h"
#include "icount.h"
#include "ppaftc_kernel.h"
#include "semihost.h"

#define PIL_MAGIC 0x4c495050u               /* "PPIL", little-endian */
#define PIL_VERSION 1u
#define N_INPUT (sizeof(ppaftc_input_t) / sizeof(int32_t))
#define N_OUTPUT (sizeof(ppaftc_output_t) / sizeof(int32_t))
#define N_STATE (sizeof(ppaftc_state_t) / sizeof(int32_t))

enum { PIL_INIT = 1, PIL_STEP = 2 };
enum { CMDLINE_MAX = 256, HELLO_WORDS = 6 };

typedef struct {
    int32_t op;
    ppaftc_input_t in;
} request_t;

typedef struct {
    int32_t op;
    uint32_t instructions;
    ppaftc_output_t out;
    ppaftc_state_t state;
} reply_t;

/* Reads exactly len bytes (a FIFO may deliver them in parts); 0 at the end of the file. */
static int read_all(int32_t handle, void *buf, uint32_t len)
{
    uint8_t *at = buf;
    while (len > 0u) {
        const uint32_t got = semihost_read(handle, at, len);
        if (got == 0u) {
            return 0;
        }
        at += got;
        len -= got;
    }
    return 1;
}

static int write_all(int32_t handle, const void *buf, uint32_t len)
{
    const uint8_t *at = buf;
    while (len > 0u) {
        const uint32_t put = semihost_write(handle, at, len);
        if (put == 0u) {
            return 0;
        }
        at += put;
        len -= put;
    }
    return 1;
}

static int32_t open_or_say(const char *path, uint32_t mode)
{
    const int32_t handle = semihost_open(path, (uint32_t)strlen(path), mode);
    if (handle < 0) {
        line_t line = {{0}, 0};
        put_str(&line, "pil: cannot open ");
        put_str(&line, path);
        emit(&line);
    }
    return handle;
}

int32_t harness_main(void)
{
    static char cmdline[CMDLINE_MAX];
    char *word[5] = {0};
    icount_t icount;
    ppaftc_state_t state;

    const int n_words = semihost_cmdline(cmdline, sizeof cmdline) < 0
                            ? 0 : split_words(cmdline, word, 5);
    const int32_t shift = n_words == 4 ? parse_small(word[3]) : -1;
    if (shift < ICOUNT_SHIFT_MIN || shift > ICOUNT_SHIFT_MAX) {
        say("pil: usage: pil IN OUT ICOUNT_SHIFT (6..20)");
        return HARNESS_EXIT_BAD_INPUT;
    }
    const uint32_t nops = icount_start(&icount, (uint32_t)shift);
    /* the bridge opens IN for writing before OUT for reading: the same order here */
    const int32_t in = open_or_say(word[1], SEMIHOST_OPEN_RB);
    const int32_t out = in < 0 ? -1 : open_or_say(word[2], SEMIHOST_OPEN_WB);
    if (out < 0) {
        return HARNESS_EXIT_BAD_INPUT;
    }
    const uint32_t hello[HELLO_WORDS] = {PIL_MAGIC, PIL_VERSION, N_INPUT, N_OUTPUT, N_STATE, nops};
    if (!write_all(out, hello, sizeof hello)) {
        return HARNESS_EXIT_BAD_INPUT;
    }

    ppaftc_init(&state);
    request_t req;
    while (read_all(in, &req, sizeof req)) {
        reply_t reply;
        memset(&reply, 0, sizeof reply);
        reply.op = req.op;
        if (req.op == PIL_INIT) {
            ppaftc_init(&state);
        } else if (req.op == PIL_STEP) {
            reply.instructions = icount_step(&icount, &state, &req.in, &reply.out);
        } else {
            say("pil: unknown request");
            return HARNESS_EXIT_BAD_INPUT;
        }
        reply.state = state;
        if (!write_all(out, &reply, sizeof reply)) {
            return HARNESS_EXIT_BAD_INPUT;
        }
    }
    semihost_close(in);
    semihost_close(out);
    return HARNESS_EXIT_MATCH;
}
