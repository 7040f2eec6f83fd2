/* structured_m.h: DAQP's search for the most violated constraint, from the structure of the
 * allocation QP (included by daqp/auxiliary.c when DAQP_STRUCTURED_M is defined: the first patch to the
 * vendored core, daqp/VENDORED.md; docs/codegen.md has the measurements).
 *
 * DAQP's rule: add the general row j with the smallest scaled slack d_j - M_j u below
 * -primal_tol * scaling_j, i.e. with the largest scaled violation scaling_j (C_j f - b_j) among the
 * rows whose raw violation C_j f - b_j exceeds primal_tol (f = Rinv (u - v), the current primal).
 * Unpatched that is m products of length 12 every iteration (388 rows at 16 facets, 5 rings). Here:
 *  - f = Rinv u - Rinv v: one triangular product a scan (Rinv v is formed once a solve);
 *  - C is block diagonal, and each nozzle's polytope rows come in FB_ROW_GROUPS groups (the cone,
 *    then one per cap band) of FB_FACETS rows: row j of group g is
 *        radial_g (cos mu_j, sin mu_j) . f_xy + vertical_g f_z <= rhs_g,   radial_g > 0,
 *    mu_j the azimuth of facet j (tables.py checks this form when generating). Within a group the
 *    raw violation is therefore largest at the facet j* whose direction has the largest projection
 *    p* of f_xy, the same j* for every group; f_xy's quadrant holds j*. So a nozzle costs 4
 *    projections and two products a group, and the row (group, j*) is the only candidate of its group.
 *    If no candidate is violated beyond primal_tol, no row is: DAQP's termination test is unchanged.
 * Among the violated candidates (and the thrust floors f_z >= T_min) the choice is DAQP's, the
 * largest scaled violation. That may be another violated row than the unpatched scan picks (it ranks a
 * group's rows by scaled violation, and the scaling differs from row to row); any violated row is a
 * valid step of the dual active-set method, and the optimum is unique (P positive definite).
 * Rows from FB_NC_HARD up to work->m (the hierarchy's wrench rows of the levels so far, the rate rows
 * of --dt) are two-sided and few: scanned as DAQP does, upper and lower side (isupper). */
#ifndef FLEXBEE_STRUCTURED_M_H
#define FLEXBEE_STRUCTURED_M_H

#include "types.h"
#include "constants.h"
#include "flexbee_alloc_data.h"

extern c_float fb_scan_y[FB_N]; /* Rinv v of the current solve (flexbee_alloc.c) */
extern int fb_ws_full; /* set when a row would be added to a full working set (flexbee_alloc.c) */
/* The exact levels' two-sided wrench rows change side instead of leaving (daqp/VENDORED.md, the fifth
 * patch); fb_flipped counts each row's flips in this solve (4 bits a row, at most 6 rows after FB_NC_HARD) */
#ifndef FB_FLIP_TWO_SIDED
#define FB_FLIP_TWO_SIDED FB_EXACT_LEVELS
#endif
#ifndef FB_FLIP_LIMIT
#define FB_FLIP_LIMIT 4
#endif
extern unsigned long fb_flipped; /* flexbee_alloc.c */

/* (FB_SCAN_SHORTCUTS 0: the four projections a quadrant and every cap candidate formed, as before; the
 * same candidates, tests/test_codegen_levels.py compares the two) */
#ifndef FB_SCAN_SHORTCUTS
#define FB_SCAN_SHORTCUTS 1
#endif
/* The cap bands' rows (groups 1.. : radial_g p + vertical_g f_z <= rhs_g, rhs_g > 0) hold for every
 * (p, f_z) with p^2 + f_z^2 below min_g rhs_g^2 / |(radial_g, vertical_g)|^2 (Cauchy-Schwarz), here with
 * a margin of 1e-4 that also covers the rounding of their raw violations: such a nozzle's cap candidates
 * are not violated and are not formed (the same candidates, fewer products). 0 when a band's rhs is not
 * positive (then every candidate is formed). Once a run, from the tables. */
static inline c_float fb_cap_inside_sq(void) {
    static c_float inside_sq = -1;
    if (inside_sq < 0) {
        int g;
        c_float least = FB_ROW_GROUPS > 1 ? -1 : 0;
        for (g = 1; g < FB_ROW_GROUPS; g++) {
            const c_float normal_sq = fb_group_radial[g] * fb_group_radial[g] + fb_group_vertical[g] * fb_group_vertical[g];
            const c_float bound = fb_group_rhs[g] > 0 ? fb_group_rhs[g] * fb_group_rhs[g] / normal_sq : 0;
            if (least < 0 || bound < least) least = bound;
        }
        inside_sq = (c_float)(1 - 1e-4) * least;
    }
    return inside_sq;
}

/* A candidate row with raw violation raw: DAQP's choice, the largest scaled violation beyond tolerance */
static inline void fb_consider(const DAQPWorkspace *work, const c_float raw, const int row, const c_float tolerance,
                               const c_float noise, c_float *best, int *add_ind) {
    c_float scaled;
    if (raw <= tolerance) return;
    if (work->sense[row] & (DAQP_ACTIVE + DAQP_IMMUTABLE)) return;
    scaled = work->scaling[row] * raw;
    if (noise < 0 && -scaled >= noise) return;
    if (scaled > *best) {
        *best = scaled;
        *add_ind = row;
    }
}

static inline int daqp_structured_most_violated(const DAQPWorkspace *work, const c_float ep, const c_float noise,
                                                c_float *min_val, int *isupper) {
#if FB_HIERARCHY
    const c_float *f = work->u; /* the levels' LDPs: Rinv = I and v = 0 (flexbee_alloc.c), so f is u */
#else
    c_float f[FB_N];
#endif
    int i, j, g, add_ind = DAQP_EMPTY_IND;
    c_float best = -*min_val; /* largest scaled violation so far (DAQP passes min_val = 0) */
    /* DAQP's test slack < bound, bound = min(ep * scaling, noise), as a test on the raw violation:
     * raw > -ep always, and raw > -noise / scaling when the noise floor is raised (cycling) */
    const c_float tolerance = -ep;
    if (work->n_active >= FB_WS_MAX) { /* full: refuse (DAQP then stops; the caller sees fb_ws_full) */
        fb_ws_full = 1;
        return DAQP_EMPTY_IND;
    }
#if !FB_HIERARCHY
    fb_rinv_times(work->u, f);
    for (i = 0; i < FB_N; i++) f[i] -= fb_scan_y[i];
#endif
    for (i = 0; i < 4; i++) {
        const c_float fx = f[3 * i], fy = f[3 * i + 1], fz = f[3 * i + 2];
        const int first = (FB_FACETS / 4) * (fy >= 0 ? (fx > 0 ? 0 : 1) : (fx <= 0 ? 2 : 3));
        int facet = first;
        c_float projection;
#if FB_FACETS == 16 && FB_SCAN_SHORTCUTS
        /* four facets a quadrant, their projections unimodal (cosines of the angle to f_xy): the
         * first largest from three of them, as the scan below picks it */
        const c_float *d = fb_facet_directions + 2 * first;
        const c_float p1 = d[2] * fx + d[3] * fy, p2 = d[4] * fx + d[5] * fy;
        (void)j;
        if (p2 > p1) {
            const c_float p3 = d[6] * fx + d[7] * fy;
            facet = p3 > p2 ? first + 3 : first + 2;
            projection = p3 > p2 ? p3 : p2;
        } else {
            const c_float p0 = d[0] * fx + d[1] * fy;
            facet = p1 > p0 ? first + 1 : first;
            projection = p1 > p0 ? p1 : p0;
        }
#else
        projection = fb_facet_directions[2 * first] * fx + fb_facet_directions[2 * first + 1] * fy;
        for (j = first + 1; j < first + FB_FACETS / 4; j++) {
            const c_float p = fb_facet_directions[2 * j] * fx + fb_facet_directions[2 * j + 1] * fy;
            if (p > projection) {
                projection = p;
                facet = j;
            }
        }
#endif
        /* row (g, facet) of each group (the cone, then the cap bands unless they hold), then the floor */
        fb_consider(work, fb_group_radial[0] * projection + fb_group_vertical[0] * fz - fb_group_rhs[0],
                    work->ms + i * FB_ROWS_PER_NOZZLE + facet, tolerance, noise, &best, &add_ind);
        if (!FB_SCAN_SHORTCUTS || projection * projection + fz * fz >= fb_cap_inside_sq())
            for (g = 1; g < FB_ROW_GROUPS; g++)
                fb_consider(work, fb_group_radial[g] * projection + fb_group_vertical[g] * fz - fb_group_rhs[g],
                            work->ms + i * FB_ROWS_PER_NOZZLE + g * FB_FACETS + facet, tolerance, noise, &best,
                            &add_ind);
        fb_consider(work, -fz - FB_FLOOR_RHS, work->ms + 4 * FB_ROWS_PER_NOZZLE + i, tolerance, noise, &best,
                    &add_ind); /* -f_z <= -T_min */
    }
    *isupper = 1;
    /* rows after the polytope and the floors (the hierarchy's wrench rows of the levels so far,
     * work->m): two-sided, scanned as DAQP does */
    for (i = FB_NC_HARD; i < work->m; i++) {
#if FB_GENERATED_M
        const c_float *m = fb_wrench_rows + FB_N * (i - FB_NC_HARD); /* the wrench rows (generated_m.h) */
#else
        const c_float *m = work->M + FB_N * i;
#endif
        c_float mu = 0, raw, scaled;
        int upper;
        if (work->sense[i] & (DAQP_ACTIVE + DAQP_IMMUTABLE)) continue;
        for (j = 0; j < FB_N; j++) mu += m[j] * work->u[j];
        /* DAQP's slacks d_upper - M u and M u - d_lower, as raw violations (divided by the scaling) */
        upper = mu - work->dupper[i] >= work->dlower[i] - mu;
        raw = (upper ? mu - work->dupper[i] : work->dlower[i] - mu) / work->scaling[i];
        if (raw <= tolerance) continue;
        scaled = work->scaling[i] * raw;
        if (noise < 0 && -scaled >= noise) continue;
        if (scaled > best) {
            best = scaled;
            add_ind = i;
            *isupper = upper;
        }
    }
    if (add_ind != DAQP_EMPTY_IND) *min_val = -best;
    return add_ind;
}

#endif /* FLEXBEE_STRUCTURED_M_H */
