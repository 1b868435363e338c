/* icount.c - SysTick instruction counting under QEMU -icount (see icount.h). */
#include "icount.h"

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_MASK 0x00FFFFFFu
#define SYSTICK_NS 40u                      /* 25 MHz processor clock of the mps2 boards */

static void systick_start(void)
{
    SYST_RVR = SYST_MASK;
    SYST_CVR = 0u;
    SYST_CSR = 5u;                          /* processor clock, enabled, no interrupt */
}

/* Ticks between two readings of the down-counting timer. */
static uint32_t ticks_between(uint32_t before, uint32_t after)
{
    return (before - after) & SYST_MASK;
}

/* Instructions in a span of ticks, rounded, at 2^shift ns per instruction. */
static uint32_t ticks_to_instructions(uint32_t ticks, uint32_t shift)
{
    return (uint32_t)(((uint64_t)ticks * SYSTICK_NS + ((uint64_t)1 << shift >> 1)) >> shift);
}

/* The timer reads of the self-check are written in assembly, so that the
 * compiler cannot schedule other instructions between them.  Under -icount
 * QEMU counts N + 1 instructions between two reads with N >= 1 instructions
 * between them (the second read itself is counted; with N = 0 it reports 2,
 * a translation-block artefact), so the overhead is measured on one NOP and
 * checked on 1000.  Not inlined: the count is only exact with the reads at
 * the same place in a function of their own. */
#define TIMED_ASM(body, t0, t1) \
    __asm__ volatile ("ldr %0, [%2]\n\t" body "ldr %1, [%2]" \
                      : "=&r"(t0), "=&r"(t1) : "r"(&SYST_CVR) : "memory")

__attribute__((noinline))
static uint32_t ticks_one_nop(void)
{
    uint32_t t0, t1;
    TIMED_ASM("nop\n\t", t0, t1);
    return ticks_between(t0, t1);
}

__attribute__((noinline))
static uint32_t ticks_nops(void)
{
    uint32_t t0, t1;
    TIMED_ASM(".rept 1000\n\tnop\n\t.endr\n\t", t0, t1);
    return ticks_between(t0, t1);
}

/* Ticks of one ppaftc_step call; not inlined, so that nothing but the
 * argument set-up lies between the two reads and the call. */
__attribute__((noinline))
static uint32_t timed_step(ppaftc_state_t *state, const ppaftc_input_t *in, ppaftc_output_t *out)
{
    const uint32_t t0 = SYST_CVR;
    ppaftc_step(state, in, out);
    return ticks_between(t0, SYST_CVR);
}

uint32_t icount_start(icount_t *ic, uint32_t shift)
{
    ic->shift = shift;
    systick_start();
    ic->overhead = ticks_to_instructions(ticks_one_nop(), shift) - 1u;
    return ticks_to_instructions(ticks_nops(), shift) - ic->overhead;
}

uint32_t icount_step(const icount_t *ic, ppaftc_state_t *state, const ppaftc_input_t *in,
                     ppaftc_output_t *out)
{
    const uint32_t ticks = timed_step(state, in, out);
    return ic->shift == 0u ? 0u : ticks_to_instructions(ticks, ic->shift) - ic->overhead;
}
