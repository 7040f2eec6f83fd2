/* generated_m.h: the rows of DAQP's M as the vendored core reads them (DAQP_M_ROW, the second patch to
 * the core, daqp/VENDORED.md). With the priority levels' identity Hessian (FB_GENERATED_M) M is the
 * scaled constraint rows themselves: a polytope row has three nonzeros, radial_g (cos mu_j, sin mu_j)
 * and vertical_g at its nozzle's forces (the sector form of structured_m.h), a thrust floor one (-1),
 * and only the six wrench rows are dense (fb_wrench_rows). So in the float32 builds (generator.py
 * generated_rows: flash is short on a single-precision FPU) the row is generated into a buffer instead
 * of read from a stored m x 12 table (18.9 KB in float at 16 facets / 5 rings). Two buffers: the
 * factorisation holds the new row (a) while it reads the working set's rows (b) one at a time; every
 * other reader holds one row at a time. Otherwise (the weighted QP, whose M = diag(s) C Rinv is dense,
 * and the double builds) the stored row. */
#ifndef FLEXBEE_GENERATED_M_H
#define FLEXBEE_GENERATED_M_H

#include "types.h"
#include "flexbee_alloc_data.h"

#if FB_GENERATED_M
extern c_float daqp_row_a[FB_N], daqp_row_b[FB_N]; /* flexbee_alloc.c */
extern int daqp_row_a_held, daqp_row_b_held;      /* the row each holds (-1: none, all zero) */

/* Row `row` of M into buf (which holds row *held): only the entries the last row set are cleared. */
static inline c_float *fb_generated_row(const int row, c_float *buf, int *held) {
    const int last = *held;
    if (row >= FB_NC_HARD) return (c_float *)(fb_wrench_rows + (row - FB_NC_HARD) * FB_N); /* stored, read only */
    if (last == row) return buf;
    if (last >= 4 * FB_ROWS_PER_NOZZLE && last < FB_NC_HARD) {
        buf[3 * (last - 4 * FB_ROWS_PER_NOZZLE) + 2] = 0;
    } else if (last >= 0 && last < 4 * FB_ROWS_PER_NOZZLE) {
        const int nozzle = last / FB_ROWS_PER_NOZZLE;
        buf[3 * nozzle] = buf[3 * nozzle + 1] = buf[3 * nozzle + 2] = 0;
    }
    if (row < 4 * FB_ROWS_PER_NOZZLE) { /* nozzle row (group g, facet j), scaled as DAQP's M */
        const int nozzle = row / FB_ROWS_PER_NOZZLE, within = row % FB_ROWS_PER_NOZZLE;
        const int g = within / FB_FACETS, j = within % FB_FACETS;
        const c_float radial = fb_scaling[row] * fb_group_radial[g];
        buf[3 * nozzle] = radial * fb_facet_directions[2 * j];
        buf[3 * nozzle + 1] = radial * fb_facet_directions[2 * j + 1];
        buf[3 * nozzle + 2] = fb_scaling[row] * fb_group_vertical[g];
    } else if (row < FB_NC_HARD) { /* thrust floor -f_z <= -T_min */
        buf[3 * (row - 4 * FB_ROWS_PER_NOZZLE) + 2] = -fb_scaling[row];
    }
    *held = row;
    return buf;
}
#define DAQP_M_ROW(work, id, buf) fb_generated_row((id) - (work)->ms, (buf), &buf##_held)

/* The columns [lo, hi) a generated row is nonzero in (the third patch, sparse-rows.patch): a polytope
 * row its nozzle's three forces, a thrust floor its f_z, a wrench row all twelve. The core's products
 * with a row (u -= M_i' lambda_i, the factorisation's M_i M_k') then skip the zeros: rows of two
 * nozzles are orthogonal without a product. */
static inline void fb_generated_span(const int row, int *lo, int *hi) {
    if (row < 4 * FB_ROWS_PER_NOZZLE) {
        *lo = 3 * (row / FB_ROWS_PER_NOZZLE);
        *hi = *lo + 3;
    } else if (row < FB_NC_HARD) {
        *lo = 3 * (row - 4 * FB_ROWS_PER_NOZZLE) + 2;
        *hi = *lo + 1;
    } else {
        *lo = 0;
        *hi = FB_N;
    }
}
#define DAQP_M_SPAN(work, id, lo, hi) fb_generated_span((id) - (work)->ms, &(lo), &(hi))
#else
#define DAQP_M_ROW(work, id, buf) ((work)->M + (work)->n * ((id) - (work)->ms))
#define DAQP_M_SPAN(work, id, lo, hi) ((lo) = 0, (hi) = (work)->n)
#endif

#endif /* FLEXBEE_GENERATED_M_H */
