/* Host timing harness: demands "w1 .. w6" one a line on stdin (at most FLEXBEE_BENCH_MAX).
 * Usage: flexbee_alloc_bench [REPEATS] < demands.txt
 * Times every call of flexbee_alloc and of flexbee_alloc_pinv with clock_gettime(CLOCK_MONOTONIC)
 * around the call, in the order given (a warm-started allocator starts from the previous demand's
 * solution, as in a control loop), after one untimed pass over all demands (caches, branch predictors).
 * With REPEATS > 1 each demand is timed that many times and the shortest is kept: before each repeat
 * the previous demand is allocated again (untimed), so every repeat starts from the same solver state
 * and the minimum is that call's compute time without the OS's preemptions. Prints one line a demand:
 *   qp_ns pinv_ns qp_status iterations */
#define _POSIX_C_SOURCE 199309L
#include "flexbee_alloc.h"

#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define FLEXBEE_BENCH_MAX 100000

static flexbee_real demands[FLEXBEE_BENCH_MAX][6];
static long qp_ns[FLEXBEE_BENCH_MAX], pinv_ns[FLEXBEE_BENCH_MAX];
static int statuses[FLEXBEE_BENCH_MAX], iterations[FLEXBEE_BENCH_MAX];

static long elapsed_ns(const struct timespec *start, const struct timespec *stop) {
    return (long)(stop->tv_sec - start->tv_sec) * 1000000000L + (long)(stop->tv_nsec - start->tv_nsec);
}

int main(int argc, char **argv) {
    double w[6];
    int n = 0, d, i, repeat;
    const int repeats = argc > 1 && atoi(argv[1]) > 1 ? atoi(argv[1]) : 1;
    flexbee_real forces[12], alpha[4], beta[4], omega[4], ropes[12];
    while (n < FLEXBEE_BENCH_MAX && scanf("%lf %lf %lf %lf %lf %lf", &w[0], &w[1], &w[2], &w[3], &w[4], &w[5]) == 6) {
        for (i = 0; i < 6; i++) demands[n][i] = (flexbee_real)w[i];
        n++;
    }
    for (d = 0; d < n; d++) (void)flexbee_alloc(demands[d], NULL, forces, alpha, beta, omega, ropes);
    for (d = 0; d < n; d++) {
        qp_ns[d] = pinv_ns[d] = -1;
        for (repeat = 0; repeat < repeats; repeat++) {
            struct timespec t0, t1, t2, t3;
            long qp, pinv;
            if (repeat > 0) /* back to the solver state this call started from */
                (void)flexbee_alloc(demands[d > 0 ? d - 1 : n - 1], NULL, forces, alpha, beta, omega, ropes);
            clock_gettime(CLOCK_MONOTONIC, &t0);
            statuses[d] = flexbee_alloc(demands[d], NULL, forces, alpha, beta, omega, ropes);
            clock_gettime(CLOCK_MONOTONIC, &t1);
            iterations[d] = flexbee_alloc_iterations();
            clock_gettime(CLOCK_MONOTONIC, &t2);
            (void)flexbee_alloc_pinv(demands[d], NULL, forces, alpha, beta, omega, ropes);
            clock_gettime(CLOCK_MONOTONIC, &t3);
            qp = elapsed_ns(&t0, &t1);
            pinv = elapsed_ns(&t2, &t3);
            if (qp_ns[d] < 0 || qp < qp_ns[d]) qp_ns[d] = qp;
            if (pinv_ns[d] < 0 || pinv < pinv_ns[d]) pinv_ns[d] = pinv;
        }
    }
    for (d = 0; d < n; d++) printf("%ld %ld %d %d\n", qp_ns[d], pinv_ns[d], statuses[d], iterations[d]);
    return 0;
}
