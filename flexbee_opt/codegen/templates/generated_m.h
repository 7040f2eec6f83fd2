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

/* (FB_ROW_PRODUCTS 0: the products through the row buffers as before, for the test that both give the
 * same numbers, tests/test_codegen_levels.py) */
#ifndef FB_ROW_PRODUCTS
#define FB_ROW_PRODUCTS 1
#endif
#if FB_ROW_PRODUCTS
/* The sixth patch (generated-products.patch): the core's products of two rows (the factorisation's
 * M_i M_k') and u -= M_i' lambda_i straight from a row's nonzeros, without generating it into a
 * buffer and reading it back (24 + 21 % of a median box call's host instructions went to those two
 * with the buffers). The same products in the same order as dot_row over the rows' common span (a
 * polytope or floor row's one to three entries; the wrench rows' Gram matrix fb_wrench_gram, formed
 * when generating in the core's precision in dot_row's order), so the same numbers. */
extern const c_float fb_wrench_gram[36]; /* flexbee_alloc_data.c */

/* A hard row's nonzeros as M holds them: returns its first column, *count of them (3 for a polytope
 * row, at its nozzle's forces; 1 for a thrust floor, at its f_z) */
static inline int fb_hard_entries(const int row, c_float e[3], int *count) {
    if (row < 4 * FB_ROWS_PER_NOZZLE) { /* (unsigned: a division by a constant without the sign fix-up) */
        const unsigned nozzle = (unsigned)row / FB_ROWS_PER_NOZZLE, within = (unsigned)row % FB_ROWS_PER_NOZZLE;
        const unsigned g = within / FB_FACETS, j = within % FB_FACETS;
        const c_float radial = fb_scaling[row] * fb_group_radial[g];
        e[0] = radial * fb_facet_directions[2 * j];
        e[1] = radial * fb_facet_directions[2 * j + 1];
        e[2] = fb_scaling[row] * fb_group_vertical[g];
        *count = 3;
        return 3 * nozzle;
    }
    e[2] = e[0] = -fb_scaling[row]; /* (e[2]: a floor's f_z entry either way) */
    *count = 1;
    return 3 * (row - 4 * FB_ROWS_PER_NOZZLE) + 2;
}

/* A row of M as the factorisation's products read it: the row added to the working set, whose
 * nonzeros are formed once for its products with every row of the working set */
typedef struct {
    int row, lo, nozzle; /* lo: its first nonzero column; nozzle: -1 for a wrench row */
    int count;           /* nonzeros from lo (3 polytope row, 1 floor, FB_N wrench row) */
    c_float e[3];
} fb_row_view;

static inline void fb_view_row(const int row, fb_row_view *v) {
    v->row = row;
    if (row >= FB_NC_HARD) {
        v->lo = 0;
        v->nozzle = -1;
        v->count = FB_N;
        return;
    }
    v->lo = fb_hard_entries(row, v->e, &v->count);
    v->nozzle = v->lo / 3;
}

/* M_v M_b' (b a 0-based general row), the sums in dot_row's order over the common span (always inlined:
 * GCC split it and called its larger part, ~1 % of a median box call's host instructions) */
#ifdef __GNUC__
#define FB_ALWAYS_INLINE __attribute__((always_inline))
#else
#define FB_ALWAYS_INLINE
#endif
static inline FB_ALWAYS_INLINE c_float fb_view_product(const fb_row_view *v, const int b) {
    c_float eb[3];
    int nb, lb;
    if (b >= FB_NC_HARD) {
        const c_float *w = fb_wrench_rows + (b - FB_NC_HARD) * FB_N;
        if (v->nozzle < 0) return fb_wrench_gram[6 * (v->row - FB_NC_HARD) + (b - FB_NC_HARD)];
        return v->count == 3 ? w[v->lo] * v->e[0] + w[v->lo + 1] * v->e[1] + w[v->lo + 2] * v->e[2]
                             : w[v->lo] * v->e[0];
    }
    if (v->nozzle >= 0 && (b < 4 * FB_ROWS_PER_NOZZLE ? (int)((unsigned)b / FB_ROWS_PER_NOZZLE) : b - 4 * FB_ROWS_PER_NOZZLE) != v->nozzle)
        return 0; /* two nozzles' rows are orthogonal */
    lb = fb_hard_entries(b, eb, &nb);
    if (v->nozzle < 0) { /* a wrench row and a hard row: over the hard row's span */
        const c_float *w = fb_wrench_rows + (v->row - FB_NC_HARD) * FB_N;
        return nb == 3 ? w[lb] * eb[0] + w[lb + 1] * eb[1] + w[lb + 2] * eb[2] : w[lb] * eb[0];
    }
    if (v->count == 3 && nb == 3) return v->e[0] * eb[0] + v->e[1] * eb[1] + v->e[2] * eb[2];
    return v->e[2] * eb[2]; /* a floor: the f_z entries */
}
#define DAQP_M_VIEW fb_row_view
#define DAQP_M_VIEW_OF(work, id, view) fb_view_row((id) - (work)->ms, &(view))
#define DAQP_M_VIEW_PRODUCT(work, view, id) fb_view_product(&(view), (id) - (work)->ms)

/* u -= M_row' li over the row's nonzeros */
static inline void fb_generated_subtract(const int row, const c_float li, c_float *u) {
    c_float e[3];
    int count, lo, j;
    if (row >= FB_NC_HARD) {
        const c_float *w = fb_wrench_rows + (row - FB_NC_HARD) * FB_N;
        for (j = 0; j < FB_N; j++) u[j] -= w[j] * li;
        return;
    }
    lo = fb_hard_entries(row, e, &count);
    if (count == 3) {
        u[lo] -= e[0] * li;
        u[lo + 1] -= e[1] * li;
        u[lo + 2] -= e[2] * li;
    } else {
        u[lo] -= e[0] * li;
    }
}
#define DAQP_M_SUBTRACT(work, id, li, u) fb_generated_subtract((id) - (work)->ms, (li), (u))
#endif /* FB_ROW_PRODUCTS */
#else
#define DAQP_M_ROW(work, id, buf) ((work)->M + (work)->n * ((id) - (work)->ms))
#define DAQP_M_SPAN(work, id, lo, hi) ((lo) = 0, (hi) = (work)->n)
#endif

#endif /* FLEXBEE_GENERATED_M_H */
