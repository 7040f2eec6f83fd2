/* print_result.h: one result line of the harnesses (host main_host.c and Cortex-M4F m4/main_m4.c
 * print the same format, so their outputs compare line by line):
 *   status iterations forces(12) alpha(4) beta(4) omega(4) ropes(12) servo(12) limit_violation */
#ifndef FLEXBEE_PRINT_RESULT_H
#define FLEXBEE_PRINT_RESULT_H

#include "flexbee_alloc.h"

#include <stdio.h>

static void flexbee_print_values(const flexbee_real *x, int n) {
    int i;
    for (i = 0; i < n; i++) printf(" %.*g", FLEXBEE_PRINT_DIGITS, (double)x[i]);
}

static void flexbee_print_result(int status, int iterations, const flexbee_real forces[12], const flexbee_real alpha[4],
                                 const flexbee_real beta[4], const flexbee_real omega[4], const flexbee_real ropes[12]) {
    flexbee_real servo[12];
    flexbee_alloc_servo(ropes, servo);
    printf("%d %d", status, iterations);
    flexbee_print_values(forces, 12);
    flexbee_print_values(alpha, 4);
    flexbee_print_values(beta, 4);
    flexbee_print_values(omega, 4);
    flexbee_print_values(ropes, 12);
    flexbee_print_values(servo, 12);
    printf(" %.*g\n", FLEXBEE_PRINT_DIGITS, (double)flexbee_alloc_limit_violation());
}

#endif /* FLEXBEE_PRINT_RESULT_H */
