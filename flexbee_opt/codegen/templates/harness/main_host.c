/* Host harness: one demand a line on stdin, "w1 .. w6" or "w1 .. w6 p1 .. p12" (previous forces),
 * "nan"/"inf" allowed. Prints one line a demand:
 *   status iterations forces(12) alpha(4) beta(4) omega(4) ropes(12) servo(12) limit_violation
 * Usage: flexbee_alloc_host [--pinv] < demands.txt */
#include "flexbee_alloc.h"
#include "print_result.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define LINE_MAX_CHARS 4096

int main(int argc, char **argv) {
    char line[LINE_MAX_CHARS];
    const int use_pinv = argc > 1 && strcmp(argv[1], "--pinv") == 0;
    while (fgets(line, sizeof line, stdin) != NULL) {
        double values[18];
        int count = 0, status;
        char *cursor = line, *end;
        flexbee_real wrench[6], previous[12], forces[12], alpha[4], beta[4], omega[4], ropes[12];
        while (count < 18) {
            double value = strtod(cursor, &end);
            if (end == cursor) break;
            values[count++] = value;
            cursor = end;
        }
        if (count == 0) continue;
        if (count != 6 && count != 18) {
            fprintf(stderr, "expected 6 or 18 numbers a line, got %d\n", count);
            return 2;
        }
        for (status = 0; status < 6; status++) wrench[status] = (flexbee_real)values[status];
        for (status = 0; status < 12 && count == 18; status++) previous[status] = (flexbee_real)values[6 + status];
        status = use_pinv ? flexbee_alloc_pinv(wrench, count == 18 ? previous : NULL, forces, alpha, beta, omega, ropes)
                          : flexbee_alloc(wrench, count == 18 ? previous : NULL, forces, alpha, beta, omega, ropes);
        flexbee_print_result(status, use_pinv ? 0 : flexbee_alloc_iterations(), forces, alpha, beta, omega, ropes);
    }
    return 0;
}
