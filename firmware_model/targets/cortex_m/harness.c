/* harness.c - replays golden vectors through ppaftc_step on a bare-metal Cortex-M.
 *
 * Command line (QEMU: -semihosting-config enable=on,target=native,arg=harness,arg=FILE,arg=SHIFT):
 *   FILE   golden vectors in the binary layout written by golden_to_bin.py
 *   SHIFT  the -icount shift QEMU runs with (optional): the instructions of
 *          every step are then counted (icount.h)
 *
 * From ppaftc_init, every row's inputs go through ppaftc_step; each word of
 * the output and of the state after the step is compared with the row.  It
 * prints the first mismatches, the mismatch count of every word, and the
 * instructions per ppaftc_step call (the call and its argument set-up
 * included).  The exit status is one of harness.h.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "console.h"
#include "counter.h"
#include "harness.h"
#include "icount.h"
#include "ppaftc_kernel.h"
#include "semihost.h"

#define GOLDEN_MAGIC 0x56475050u            /* "PPGV", little-endian */
#define GOLDEN_VERSION 1u
#define N_INPUT (sizeof(ppaftc_input_t) / sizeof(int32_t))
#define N_OUTPUT (sizeof(ppaftc_output_t) / sizeof(int32_t))
#define N_STATE (sizeof(ppaftc_state_t) / sizeof(int32_t))
#define N_CHECKED (N_OUTPUT + N_STATE)
#define ROW_WORDS (N_INPUT + N_CHECKED)

enum {
    HEADER_WORDS = 8,      /* magic, version, inputs, outputs, state words, rows, first step, name bytes */
    NAMES_MAX = 2048,
    CHUNK_ROWS = 64,
    MAX_REPORTED = 20
};

static int32_t rows[CHUNK_ROWS][ROW_WORDS];
static char names[NAMES_MAX];
static uint32_t mismatches[N_CHECKED];

/* ---- golden file ------------------------------------------------------ */

typedef struct {
    int32_t handle;
    uint32_t n_rows;
    int32_t first_step;
    const char *name[N_CHECKED];
} golden_t;

static int read_words(int32_t handle, void *buf, uint32_t bytes)
{
    return semihost_read(handle, buf, bytes) == bytes;
}

/* Opens the file and checks that its layout is this kernel's; 0 on success. */
static int golden_open(golden_t *g, const char *path)
{
    uint32_t h[HEADER_WORDS];
    g->handle = semihost_open_rb(path, (uint32_t)strlen(path));
    if (g->handle < 0) {
        line_t line = {{0}, 0};
        put_str(&line, "harness: cannot open ");
        put_str(&line, path);
        emit(&line);
        return -1;
    }
    if (!read_words(g->handle, h, sizeof h) || h[0] != GOLDEN_MAGIC || h[1] != GOLDEN_VERSION) {
        say("harness: not a golden-vector file of version 1 (see golden_to_bin.py)");
        return -1;
    }
    if (h[2] != N_INPUT || h[3] != N_OUTPUT || h[4] != N_STATE) {
        line_t line = {{0}, 0};
        put_str(&line, "harness: the file has ");
        put_u32(&line, h[2]); put_str(&line, " input, ");
        put_u32(&line, h[3]); put_str(&line, " output and ");
        put_u32(&line, h[4]); put_str(&line, " state words; this kernel has ");
        put_u32(&line, N_INPUT); put_str(&line, ", ");
        put_u32(&line, N_OUTPUT); put_str(&line, " and ");
        put_u32(&line, N_STATE);
        emit(&line);
        return -1;
    }
    if (h[7] >= NAMES_MAX || h[7] % 4u != 0u || !read_words(g->handle, names, h[7])) {
        say("harness: malformed word names in the golden file");
        return -1;
    }
    if (h[5] == 0u) {
        say("harness: the golden file has no rows");   /* nothing checked is no pass */
        return -1;
    }
    g->n_rows = h[5];
    g->first_step = (int32_t)h[6];
    /* names: N_CHECKED NUL-terminated strings, output words then state words */
    size_t at = 0;
    for (size_t i = 0; i < N_CHECKED; ++i) {
        if (at >= h[7]) {
            say("harness: too few word names in the golden file");
            return -1;
        }
        g->name[i] = &names[at];
        at += strlen(&names[at]) + 1u;
    }
    return 0;
}

static void report_mismatch(int32_t step, const char *name, int32_t expected, int32_t got)
{
    line_t line = {{0}, 0};
    put_str(&line, "mismatch step ");
    put_i32(&line, step);
    put_str(&line, " ");
    put_str(&line, name);
    put_str(&line, ": expected ");
    put_i32(&line, expected);
    put_str(&line, ", got ");
    put_i32(&line, got);
    emit(&line);
}

/* Steps one row; the number of mismatching words. */
static uint32_t check_row(const golden_t *g, ppaftc_state_t *state, const int32_t *row,
                          int32_t step, counter_t *counter, uint32_t *reported)
{
    ppaftc_input_t in;
    ppaftc_output_t out;
    int32_t got[N_CHECKED];
    memcpy(&in, row, sizeof in);
    const uint32_t instructions = icount_step(&counter->icount, state, &in, &out);
    if (counter->icount.shift != 0u) {
        count_step(counter, instructions);
    }
    memcpy(got, &out, sizeof out);
    memcpy(&got[N_OUTPUT], state, sizeof *state);
    uint32_t wrong = 0;
    for (size_t i = 0; i < N_CHECKED; ++i) {
        const int32_t expected = row[N_INPUT + i];
        if (got[i] != expected) {
            ++wrong;
            ++mismatches[i];
            if (*reported < MAX_REPORTED) {
                report_mismatch(step, g->name[i], expected, got[i]);
                ++*reported;
            }
        }
    }
    return wrong;
}

int32_t harness_main(void)
{
    char *file = NULL;
    golden_t g;
    counter_t counter = COUNTER_INIT;
    ppaftc_state_t state;
    uint32_t reported = 0, wrong = 0;

    const int32_t status = harness_arguments("harness", &file, &counter);
    if (status != HARNESS_EXIT_MATCH) {
        return status;
    }
    if (golden_open(&g, file) != 0) {
        return HARNESS_EXIT_BAD_INPUT;
    }

    ppaftc_init(&state);
    uint32_t done = 0;
    while (done < g.n_rows) {
        const uint32_t n = g.n_rows - done < CHUNK_ROWS ? g.n_rows - done : CHUNK_ROWS;
        if (!read_words(g.handle, rows, n * sizeof rows[0])) {
            say("harness: the golden file ends before its last row");
            return HARNESS_EXIT_BAD_INPUT;
        }
        for (uint32_t r = 0; r < n; ++r) {
            wrong += check_row(&g, &state, rows[r], g.first_step + (int32_t)(done + r),
                               &counter, &reported);
        }
        done += n;
    }
    semihost_close(g.handle);

    for (size_t i = 0; i < N_CHECKED; ++i) {
        line_t line = {{0}, 0};
        put_str(&line, "mismatching words ");
        put_str(&line, g.name[i]);
        put_str(&line, ": ");
        put_u32(&line, mismatches[i]);
        emit(&line);
    }
    print_counter(&counter, done);
    line_t line = {{0}, 0};
    put_str(&line, "steps ");
    put_u32(&line, done);
    put_str(&line, ", mismatching words ");
    put_u32(&line, wrong);
    emit(&line);
    return wrong == 0u ? HARNESS_EXIT_MATCH : HARNESS_EXIT_MISMATCH;
}
