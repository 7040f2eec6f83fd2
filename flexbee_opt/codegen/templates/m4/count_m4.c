/* Cortex-M4F instruction counter: under `qemu-system-arm -icount shift=0` QEMU's virtual clock advances
 * 1 ns per guest instruction, so the SysTick (processor clock) counts instructions at a fixed ratio,
 * measured here first on a loop of known length. Prints, over semihosting:
 *   calibrate LOOPS INSTRUCTIONS_PER_LOOP TICKS
 *   status iterations qp_ticks pinv_ticks            (one line a demand of demands.c, in order)
 * An instruction count, not cycles: a Cortex-M4 takes at least one cycle per instruction (loads,
 * taken branches and divisions more), so instructions / clock is a lower bound on the time. */
#include "flexbee_alloc.h"
#include "demands.h"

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

int main(void) {
    int d;
    SYST_RVR = 0xFFFFFFUL;
    SYST_CVR = 0;
    SYST_CSR = 5; /* enabled, processor clock, no interrupt */
    printf("calibrate %lu %d %lu\n", CALIBRATION_LOOPS, INSTRUCTIONS_PER_LOOP, calibration_ticks());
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
    return 0;
}
