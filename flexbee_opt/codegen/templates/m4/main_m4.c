/* Cortex-M4F harness: allocates the demands of demands.c and prints each result in the host
 * harness's format (main_host.c), over semihosting. */
#include "flexbee_alloc.h"
#include "demands.h"

#include <stdio.h>

static void print_values(const flexbee_real *x, int n) {
    int i;
    for (i = 0; i < n; i++) printf(" %.*g", FLEXBEE_PRINT_DIGITS, (double)x[i]);
}

int main(void) {
    int d;
    for (d = 0; d < FLEXBEE_DEMO_COUNT; d++) {
        flexbee_real forces[12], alpha[4], beta[4], omega[4], ropes[12], servo[12];
        const flexbee_real *previous = flexbee_demo_has_previous[d] ? flexbee_demo_previous[d] : NULL;
        const int status = flexbee_alloc(flexbee_demo_wrenches[d], previous, forces, alpha, beta, omega, ropes);
        flexbee_alloc_servo(ropes, servo);
        printf("%d %d", status, flexbee_alloc_iterations());
        print_values(forces, 12);
        print_values(alpha, 4);
        print_values(beta, 4);
        print_values(omega, 4);
        print_values(ropes, 12);
        print_values(servo, 12);
        printf("\n");
    }
    return 0;
}
