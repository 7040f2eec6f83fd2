/* Cortex-M4F harness: allocates the demands of demands.c and prints each result in the host
 * harness's format (main_host.c), over semihosting. */
#include "flexbee_alloc.h"
#include "demands.h"
#include "harness/print_result.h"

int main(void) {
    int d;
    for (d = 0; d < FLEXBEE_DEMO_COUNT; d++) {
        flexbee_real forces[12], alpha[4], beta[4], omega[4], ropes[12];
        const flexbee_real *previous = flexbee_demo_has_previous[d] ? flexbee_demo_previous[d] : NULL;
        const int status = flexbee_alloc(flexbee_demo_wrenches[d], previous, forces, alpha, beta, omega, ropes);
        flexbee_print_result(status, flexbee_alloc_iterations(), forces, alpha, beta, omega, ropes);
    }
    return 0;
}
