/* harness_f32.c - replays float64 golden steps through the float32 kernel on a Cortex-M4F.
 *
 * Command line (QEMU: -semihosting-config enable=on,target=native,arg=harness_f32,arg=FILE,arg=SHIFT):
 *   FILE   golden_vectors_f32.bin as `ppaftc export --arith float32` writes it
 *   SHIFT  the -icount shift QEMU runs with (optional): instructions per step
 *
 * From ppaftc_init, every row's inputs go through ppaftc_step, and the command
 * is compared with the float64 law's within the file's tolerance (volts): float32
 * is not bit-exact across toolchains, so the check is a bound, not equality.
 * It prints the steps outside the bound (the first ones), the largest error
 * in microvolts and the instructions per step.  Exit status: harness.h.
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

#define GOLDEN_F32_MAGIC 0x46475050u        /* "PPGF", little-endian */
#define GOLDEN_F32_VERSION 1u

enum {
    HEADER_WORDS = 5,      /* magic, version, rows, first step, tolerance (float bits) */
    ROW_WORDS = 5,         /* y, yd, dyd, ddyd, v of the float64 law (float bits) */
    CHUNK_ROWS = 64,
    MAX_REPORTED = 20
};

static float rows[CHUNK_ROWS][ROW_WORDS];

static int read_bytes(int32_t handle, void *buf, uint32_t bytes)
{
    return semihost_read(handle, buf, bytes) == bytes;
}

static uint32_t microvolts(float v)
{
    const float uv = v * 1e6f + 0.5f;
    return uv >= 4294967040.0f ? UINT32_MAX : (uint32_t)uv;
}

static void report(int32_t step, float expected, float got)
{
    line_t line = {{0}, 0};
    put_str(&line, "outside tolerance step ");
    put_i32(&line, step);
    put_str(&line, ": expected ");
    put_i32(&line, (int32_t)(expected * 1e6f));
    put_str(&line, " uV, got ");
    put_i32(&line, (int32_t)(got * 1e6f));
    put_str(&line, " uV");
    emit(&line);
}

int32_t harness_main(void)
{
    char *file = NULL;
    counter_t counter = COUNTER_INIT;
    uint32_t header[HEADER_WORDS];
    uint32_t outside = 0, done = 0;
    float tolerance, worst = 0.0f;
    ppaftc_state_t state;

    const int32_t status = harness_arguments("harness_f32", &file, &counter);
    if (status != HARNESS_EXIT_MATCH) {
        return status;
    }
    const int32_t handle = semihost_open_rb(file, (uint32_t)strlen(file));
    if (handle < 0 || !read_bytes(handle, header, sizeof header)
            || header[0] != GOLDEN_F32_MAGIC || header[1] != GOLDEN_F32_VERSION || header[2] == 0u) {
        say("harness_f32: not a non-empty float32 golden file of version 1");
        return HARNESS_EXIT_BAD_INPUT;
    }
    memcpy(&tolerance, &header[4], sizeof tolerance);

    ppaftc_init(&state);
    while (done < header[2]) {
        const uint32_t n = header[2] - done < CHUNK_ROWS ? header[2] - done : CHUNK_ROWS;
        if (!read_bytes(handle, rows, n * sizeof rows[0])) {
            say("harness_f32: the golden file ends before its last row");
            return HARNESS_EXIT_BAD_INPUT;
        }
        for (uint32_t r = 0; r < n; ++r) {
            ppaftc_input_t in = {rows[r][0], rows[r][1], rows[r][2], rows[r][3]};
            ppaftc_output_t out;
            const uint32_t instructions = icount_step(&counter.icount, &state, &in, &out);
            const float err = out.v > rows[r][4] ? out.v - rows[r][4] : rows[r][4] - out.v;
            if (counter.icount.shift != 0u) {
                count_step(&counter, instructions);
            }
            /* (a NaN command fails too: it compares false with everything) */
            if (!(err <= tolerance)) {
                if (outside < MAX_REPORTED) {
                    report((int32_t)header[3] + (int32_t)(done + r), rows[r][4], out.v);
                }
                ++outside;
            }
            worst = err > worst ? err : worst;
        }
        done += n;
    }
    semihost_close(handle);

    print_counter(&counter, done);
    line_t line = {{0}, 0};
    put_str(&line, "steps ");
    put_u32(&line, done);
    put_str(&line, ", outside tolerance ");
    put_u32(&line, outside);
    put_str(&line, ", max error ");
    put_u32(&line, microvolts(worst));
    put_str(&line, " uV, tolerance ");
    put_u32(&line, microvolts(tolerance));
    put_str(&line, " uV");
    emit(&line);
    return outside == 0u ? HARNESS_EXIT_MATCH : HARNESS_EXIT_MISMATCH;
}
