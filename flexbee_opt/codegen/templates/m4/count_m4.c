/* Cortex-M4F instruction counter: under `qemu-system-arm -icount shift=0` QEMU's virtual clock advances
 * 1 ns per guest instruction, so the SysTick (processor clock) counts instructions at a fixed ratio,
 * measured here first on a loop of known length. Prints, over semihosting:
 *   calibrate LOOPS INSTRUCTIONS_PER_LOOP TICKS
 *   status iterations qp_ticks pinv_ticks            (one line a demand of demands.c, in order)
 *   each SET CALL STATUS INSTRUCTIONS ITERATIONS     (built with COUNT_EACH=1 only: every call of the sets)
 * and ends with one JSON line per seeded set of count_sets.c (the contract of issue 15), e.g.
 *   {"target": "m4f", "precision": "float32", "set": "box", "calls": 300, "median": 91234, "p99": 250210, "max": 353456}
 * with instructions per flexbee_alloc call (median, p99 = the ceil(0.99 calls)-th smallest, max); each
 * set starts from a fresh solver history (the first call of a set cannot warm start).
 * An instruction count, not cycles: a Cortex-M4 takes at least one cycle per instruction (loads,
 * taken branches and divisions more), so instructions / clock is a lower bound on the time. */
#include "flexbee_alloc.h"
#include "demands.h"
#include "count_sets.h"

#include <stdio.h>

#define SYST_CSR (*(volatile unsigned long *)0xE000E010UL)
#define SYST_RVR (*(volatile unsigned long *)0xE000E014UL)
#define SYST_CVR (*(volatile unsigned long *)0xE000E018UL)
#define CALIBRATION_LOOPS 100000UL
#define INSTRUCTIONS_PER_LOOP 8 /* six nops, subs, bne */

static unsigned long ticks_between(unsigned long start, unsigned long stop) {
    return (start - stop) & 0xFFFFFFUL; /* SysTick counts down, 24 bits */
}

static unsigned long calibration_ticks(void) {
    unsigned long start, stop, loops = CALIBRATION_LOOPS;
    start = SYST_CVR;
    __asm volatile("1: nop\n\tnop\n\tnop\n\tnop\n\tnop\n\tnop\n\tsubs %0, %0, #1\n\tbne 1b" : "+r"(loops) : : "cc");
    stop = SYST_CVR;
    return ticks_between(start, stop);
}

/* The build's core: a double-precision FPU (FPv5-D16, __ARM_FP bit 3) is the Cortex-M7 build. */
#if defined(__ARM_FP) && (__ARM_FP & 8)
#define FLEXBEE_COUNT_TARGET "m7"
#else
#define FLEXBEE_COUNT_TARGET "m4f"
#endif
#ifdef FLEXBEE_ALLOC_FLOAT32
#define FLEXBEE_COUNT_PRECISION "float32"
#else
#define FLEXBEE_COUNT_PRECISION "double"
#endif

static unsigned long set_counts[FLEXBEE_COUNT_CALLS];

static void sort_counts(unsigned long *x, int n) { /* insertion sort: 300 values, once a set */
    int i, j;
    for (i = 1; i < n; i++) {
        const unsigned long v = x[i];
        for (j = i; j > 0 && x[j - 1] > v; j--) x[j] = x[j - 1];
        x[j] = v;
    }
}

static void count_set(int set, unsigned long long instructions, unsigned long ticks) {
    int d;
    for (d = 0; d < FLEXBEE_COUNT_CALLS; d++) {
        flexbee_real forces[12], alpha[4], beta[4], omega[4], ropes[12];
        unsigned long t0, t1;
        t0 = SYST_CVR;
        const int status = flexbee_alloc(flexbee_count_wrenches[set][d], NULL, forces, alpha, beta, omega, ropes);
        t1 = SYST_CVR;
        /* instructions = ticks x (calibration instructions / calibration ticks), rounded */
        set_counts[d] = (unsigned long)((ticks_between(t0, t1) * instructions + ticks / 2) / ticks);
#ifdef FLEXBEE_COUNT_EACH /* make run-m4-count COUNT_EACH=1: also "each SET CALL STATUS INSTRUCTIONS ITERATIONS" */
        printf("each %d %d %d %lu %d\n", set, d, status, set_counts[d], flexbee_alloc_iterations());
#else
        (void)status;
#endif
    }
    sort_counts(set_counts, FLEXBEE_COUNT_CALLS);
    printf("{\"target\": \"%s\", \"precision\": \"%s\", \"set\": \"%s\", \"calls\": %d, \"median\": %lu, "
           "\"p99\": %lu, \"max\": %lu}\n", FLEXBEE_COUNT_TARGET, FLEXBEE_COUNT_PRECISION, flexbee_count_set_names[set],
           FLEXBEE_COUNT_CALLS, set_counts[FLEXBEE_COUNT_CALLS / 2],
           set_counts[(99 * FLEXBEE_COUNT_CALLS + 99) / 100 - 1], set_counts[FLEXBEE_COUNT_CALLS - 1]);
}

int main(void) {
    int d;
    unsigned long cal_ticks;
    SYST_RVR = 0xFFFFFFUL;
    SYST_CVR = 0;
    SYST_CSR = 5; /* enabled, processor clock, no interrupt */
    cal_ticks = calibration_ticks();
    printf("calibrate %lu %d %lu\n", CALIBRATION_LOOPS, INSTRUCTIONS_PER_LOOP, cal_ticks);
    for (d = 0; d < FLEXBEE_DEMO_COUNT; d++) {
        flexbee_real forces[12], alpha[4], beta[4], omega[4], ropes[12];
        const flexbee_real *previous = flexbee_demo_has_previous[d] ? flexbee_demo_previous[d] : NULL;
        unsigned long t0, t1, t2;
        int status, iterations;
        t0 = SYST_CVR;
        status = flexbee_alloc(flexbee_demo_wrenches[d], previous, forces, alpha, beta, omega, ropes);
        t1 = SYST_CVR;
        iterations = flexbee_alloc_iterations();
        (void)flexbee_alloc_pinv(flexbee_demo_wrenches[d], previous, forces, alpha, beta, omega, ropes);
        t2 = SYST_CVR;
        printf("%d %d %lu %lu\n", status, iterations, ticks_between(t0, t1), ticks_between(t1, t2));
    }
    for (d = 0; d < FLEXBEE_COUNT_SETS; d++) {
        flexbee_alloc_reset();
        count_set(d, (unsigned long long)CALIBRATION_LOOPS * INSTRUCTIONS_PER_LOOP, cal_ticks);
    }
    return 0;
}
