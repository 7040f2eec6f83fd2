/* flexbee_alloc.c: the allocation chain (this file is the same for every parameter set; the numbers
 * are in flexbee_alloc_data.c). It mirrors flexbee_opt.allocation (qp.py, base.py, mixer.py, pinv.py):
 *
 *   0. the demand clipped to qp.demand_cap (100 x anything attainable) for solving, as qp.py does;
 *   1. presolve: f = A+ w; if it satisfies every QP constraint it is the QP's optimum;
 *   2. otherwise the QP (qp_problem.py) by DAQP's dual active-set core on its static LDP workspace,
 *      at most FLEXBEE_ALLOC_MAX_ITERATIONS iterations;
 *   3. the answer clipped into the true nozzle limits if round-off left it outside (pinv.clip_to_limits);
 *   4. the saturating soft mixer down to ropes (fb_command, shared with the pinv); status from the
 *      relative wrench error of the commanded forces.
 * Generated with --method pinv (FB_METHOD_PINV 1), flexbee_alloc() is flexbee_alloc_pinv(): the paper's
 * allocator with the same contract (the QP code is still compiled; a linker with --gc-sections drops it).
 * flexbee_alloc_pinv() is the twin of make_allocator("pinv"): f = A+ w, then the same mixer, which
 * commands the closest force the nozzle can produce; status 3 (FLEXBEE_ALLOC_LIMIT) is Python's
 * "degraded" (docs/codegen.md, pinv).
 */
#include "flexbee_alloc.h"
#include "flexbee_alloc_data.h"
#include "daqp.h"

#include <float.h>
#include <math.h>
#include <stddef.h>

#ifdef FLEXBEE_ALLOC_FLOAT32
#define FB_SQRT sqrtf
#define FB_ATAN2 atan2f
#define FB_SIN sinf
#define FB_COS cosf
#define FB_REAL_MAX FLT_MAX
#else
#define FB_SQRT sqrt
#define FB_ATAN2 atan2
#define FB_SIN sin
#define FB_COS cos
#define FB_REAL_MAX DBL_MAX
#endif
#define FB_PI ((flexbee_real)3.14159265358979323846)
#ifdef DAQP_SINGLE_PRECISION
#define FB_C_SQRT sqrtf /* the solver's type: no double routine on the Cortex-M4F */
#else
#define FB_C_SQRT sqrt
#endif

/* The solver core runs in double (c_float) in both builds: the QP's Hessian has condition number
 * ~4e8 (wrench weights 1e6 against the 1e-4 null-space regulariser), beyond what a single-precision
 * active-set factorisation resolves (docs/codegen.md, float32). flexbee_real is the interface and mixer type. */
#if !FB_HIERARCHY
typedef char fb_solver_is_double[(sizeof(c_float) == sizeof(double)) ? 1 : -1];
#endif
/* --priorities hierarchy: the levels of qp_hierarchy.py (identity Hessian, unit rows); its soft rows at
 * rho 1e-4 are beyond a float core (docs/codegen.md, float32). --priorities levels (FB_EXACT_LEVELS): each
 * level met exactly by hard rows when it can be, soft at rho 1e-2 only when not: with --float32 the core
 * is built with DAQP_SINGLE_PRECISION (c_float = float), which carries these LDPs to its double twin's 5 mN. */

/* ---- DAQP workspace: static arrays, the constant ones are the generated tables ---- */
static c_float ws_dupper[FB_NC]; /* weighted: all constraints are upper bounds, dlower is the constant fb_no_lower */
#if FB_HIERARCHY || FB_RATE_LIMITS
static c_float ws_dlower[FB_NC]; /* the rows after the hard ones (wrench rows, rate rows) are two-sided */
#define FB_DLOWER ws_dlower
#else
#define FB_DLOWER ((c_float *)fb_no_lower)
#endif
c_float fb_scan_y[FB_N]; /* Rinv v of the current solve (structured_m.h) */
static int ws_sense[FB_NC];
static c_float ws_v[FB_N], ws_u[FB_N], ws_xold[FB_N];
/* working-set capacity FB_WS_MAX (flexbee_alloc_data.h): n + 1, and one more per soft row (a soft row
 * adds rho to its pivot, so it does not use up a degree of freedom: DAQP sizes these n + ns + 1). The
 * structured search refuses to add a row to a full working set and sets fb_ws_full: the solve then
 * ends as a fallback instead of writing past the buffers (a float factorisation at a degenerate vertex
 * of the polytope may not see a dependent row). */
int fb_ws_full = 0;
unsigned long fb_flipped = 0; /* structured_m.h: the flips of the two-sided rows in this solve */
static c_float ws_lam[FB_WS_MAX], ws_lam_star[FB_WS_MAX], ws_D[FB_WS_MAX], ws_xldl[FB_WS_MAX], ws_zldl[FB_WS_MAX];
static c_float ws_L[FB_WS_MAX * (FB_WS_MAX + 1) / 2];
static int ws_WS[FB_WS_MAX];
static int ws_prox_mask[FB_N];

static DAQPSettings fb_settings = {
    .primal_tol = FB_PRIMAL_TOL, .dual_tol = FB_DUAL_TOL, .zero_tol = FB_ZERO_TOL, .pivot_tol = FB_PIVOT_TOL,
    .progress_tol = FB_PROGRESS_TOL, .cycle_tol = FB_CYCLE_TOL, .iter_limit = FLEXBEE_ALLOC_MAX_ITERATIONS,
#if FB_HIERARCHY
    .fval_bound = DAQP_INF, .eps_prox = 0, .eta_prox = DAQP_DEFAULT_ETA, .rho_soft = FB_SOFT_RHO,
#else
    .fval_bound = DAQP_INF, .eps_prox = 0, .eta_prox = DAQP_DEFAULT_ETA, .rho_soft = DAQP_DEFAULT_RHO_SOFT,
#endif
    .rel_subopt = 0, .abs_subopt = 0, .sing_tol = FB_SING_TOL, .refactor_tol = FB_REFACTOR_TOL,
    .time_limit = 0, .w_soft = 0, .eq_reduction = DAQP_EQ_REDUCTION_OFF, .presolve = 0,
};

/* DAQP only reads M, dlower, Rinv and scaling after set-up; the casts drop const for its struct's sake.
 * With the priority levels M is not stored: the core generates its rows (generated_m.h). */
#if FB_GENERATED_M
#define FB_STORED_M NULL
c_float daqp_row_a[FB_N], daqp_row_b[FB_N]; /* the rows the core generates (generated_m.h) */
int daqp_row_a_held = -1, daqp_row_b_held = -1;
#else
#define FB_STORED_M ((c_float *)fb_M)
#endif
static DAQPWorkspace fb_work = {
    .qp = NULL, .n = FB_N, .m = FB_NC, .ms = 0,
    .M = FB_STORED_M, .dupper = ws_dupper, .dlower = FB_DLOWER, .Rinv = (c_float *)fb_Rinv, .v = ws_v,
    .sense = ws_sense, .scaling = (c_float *)fb_scaling, .RinvD = NULL,
    .x = ws_u, .xold = ws_xold, .lam = ws_lam, .lam_star = ws_lam_star, .u = ws_u, .fval = 0,
    .L = ws_L, .D = ws_D, .xldl = ws_xldl, .zldl = ws_zldl, .reuse_ind = 0,
    .WS = ws_WS, .n_active = 0, .iterations = 0, .sing_ind = DAQP_EMPTY_IND,
    .prox_mask = ws_prox_mask, .n_prox = 0, .soft_slack = 0, .settings = &fb_settings,
    .bnb = NULL, .outer_iter = 1, .hierarchy = NULL, .avi = NULL, .eq = NULL, .timer = NULL, .Mu = NULL,
    .rho_ls = NULL, .rho_us = NULL, .w_ls = NULL, .w_us = NULL, .state = 0,
};

static int fb_last_iterations = 0;
static flexbee_real fb_last_limit_violation = 0;

int flexbee_alloc_iterations(void) { return fb_last_iterations; }

flexbee_real flexbee_alloc_limit_violation(void) { return fb_last_limit_violation; }

/* ---- small helpers ---- */
static int fb_all_finite(const flexbee_real *x, int n) {
    int i;
    for (i = 0; i < n; i++)
        if (x[i] - x[i] != 0) return 0; /* inf - inf and NaN - NaN are NaN: isfinite without a libcall */
    return 1;
}

static flexbee_real fb_clip(flexbee_real x, flexbee_real lo, flexbee_real hi) {
    return x < lo ? lo : (x > hi ? hi : x);
}

/* sqrt(x^2 + y^2) without overflow up to the type's largest number, as numpy.hypot in mixer.py and
 * limits.py: a demand of 1e200 N (1e38 in float) still gives finite norms, hence the same commands.
 * The plain formula unless the squares overflowed (then inf, or NaN from a NaN input: rescaled). */
static flexbee_real fb_hypot(flexbee_real x, flexbee_real y) {
    const flexbee_real squares = x * x + y * y;
    flexbee_real big, small;
    if (squares <= FB_REAL_MAX) return FB_SQRT(squares);
    big = x < 0 ? -x : x;
    small = y < 0 ? -y : y;
    if (small > big) {
        const flexbee_real swap = big;
        big = small;
        small = swap;
    }
    small /= big;
    return big * FB_SQRT(1 + small * small);
}

void flexbee_alloc_achieved(const flexbee_real forces[12], flexbee_real wrench[6]) {
    int i, j;
    for (i = 0; i < 6; i++) {
        flexbee_real sum = 0;
        for (j = 0; j < FB_N; j++) sum += fb_A[i * FB_N + j] * forces[j];
        wrench[i] = sum;
    }
}

/* Clipped to the servo travel as mixer.py does for round-off: the mixer's ropes keep it by construction. */
void flexbee_alloc_servo(const flexbee_real ropes[12], flexbee_real servo[12]) {
    int k;
    for (k = 0; k < 12; k++)
        servo[k] = fb_clip((FB_NOZZLE_LENGTH - ropes[k]) / FB_REEL_RADIUS, -FB_SERVO_TRAVEL, FB_SERVO_TRAVEL);
}

/* Largest breach [N] of the tilt cone and the thrust band (limits.limit_violation), 0 if none; the
 * type's largest number (limits.BREACH_OVERFLOW) when the breach itself overflows. */
static flexbee_real fb_limit_violation(const flexbee_real f[12]) {
    flexbee_real cone_max = -INFINITY, norm_min = FB_REAL_MAX, norm_max = 0, breach = 0;
    int i, overflow = 0;
    for (i = 0; i < 4; i++) {
        const flexbee_real *fi = f + 3 * i;
        const flexbee_real horizontal = fb_hypot(fi[0], fi[1]);
        const flexbee_real norm = fb_hypot(horizontal, fi[2]);
        const flexbee_real cone = horizontal - FB_TAN_ALPHA_MAX * fi[2];
        if (!(norm <= FB_REAL_MAX) || cone != cone || cone > FB_REAL_MAX) overflow = 1; /* inf or NaN */
        if (cone > cone_max) cone_max = cone;
        if (norm > norm_max) norm_max = norm;
        if (norm < norm_min) norm_min = norm;
    }
    if (overflow || !(cone_max >= -FB_REAL_MAX)) return FB_REAL_MAX; /* numpy: a non-finite max */
    if (cone_max > breach) breach = cone_max;
    if (FB_THRUST_MIN - norm_min > breach) breach = FB_THRUST_MIN - norm_min;
    if (norm_max - FB_THRUST_MAX > breach) breach = norm_max - FB_THRUST_MAX;
    return breach;
}

/* Each nozzle's tilt clipped to alpha_max and its thrust into the band (pinv.clip_to_limits). */
static void fb_clip_to_limits(flexbee_real f[12]) {
    int i;
    for (i = 0; i < 4; i++) {
        flexbee_real *fi = f + 3 * i;
        const flexbee_real horizontal = FB_SQRT(fi[0] * fi[0] + fi[1] * fi[1]);
        const flexbee_real norm = FB_SQRT(fi[0] * fi[0] + fi[1] * fi[1] + fi[2] * fi[2]);
        flexbee_real alpha = FB_ATAN2(horizontal, fi[2]);
        const flexbee_real beta = FB_ATAN2(fi[1], fi[0]);
        const flexbee_real thrust = fb_clip(norm, FB_THRUST_MIN, FB_THRUST_MAX);
        if (alpha > FB_ALPHA_MAX) alpha = FB_ALPHA_MAX;
        fi[0] = thrust * FB_SIN(alpha) * FB_COS(beta);
        fi[1] = thrust * FB_SIN(alpha) * FB_SIN(beta);
        fi[2] = thrust * FB_COS(alpha);
    }
}

/* The documented safe command: previous if given and within the limits, else every nozzle straight
 * with the demanded Fz shared equally (hover thrust if Fz itself is not finite), clipped into the band. */
static void fb_safe_forces(flexbee_real fz, const flexbee_real *previous, flexbee_real f[12]) {
    int i;
    flexbee_real thrust;
    if (previous != NULL && fb_limit_violation(previous) <= FB_PREVIOUS_TOLERANCE) {
        for (i = 0; i < 12; i++) f[i] = previous[i];
        return;
    }
    thrust = fb_clip(isfinite(fz) ? fz / 4 : FB_HOVER_THRUST, FB_THRUST_MIN, FB_THRUST_MAX);
    for (i = 0; i < 4; i++) {
        f[3 * i] = 0;
        f[3 * i + 1] = 0;
        f[3 * i + 2] = thrust;
    }
}

/* Soft mixer (mixer.SoftMixer.mix at the nominal length), the hardware boundary of both allocators: it
 * never commands a tilt beyond alpha_max or a thrust outside [T_min, T_max]. A force outside the tilt
 * cone becomes the closest force the cone holds, |f| cos(alpha - alpha_max) on its edge at the same
 * azimuth (the apex, so straight at T_min, past a right angle: a downward force); a straight nozzle or
 * one with (next to) no thrust keeps the previous azimuth. out (not f) gets the commands' forces
 * T (sin a cos b, sin a sin b, cos a), f itself for a nozzle that did not saturate (mixer.py rebuilds
 * every nozzle once one saturated: the same to round-off). The rebuild takes no trigonometry: a is 0,
 * alpha_max (sin and cos generated) or, when only the thrust was clipped, f's own, so f scaled by T / |f|
 * (the qp's answers saturate by round-off on many calls). Returns 1 when any nozzle saturated. */
static int fb_mix(const flexbee_real f[12], const flexbee_real *previous, flexbee_real out[12], flexbee_real alpha[4],
                  flexbee_real beta[4], flexbee_real omega[4], flexbee_real ropes[12]) {
    int i, k, saturated = 0;
    for (i = 0; i < 4; i++) {
        const flexbee_real *fi = f + 3 * i;
        const flexbee_real horizontal = fb_hypot(fi[0], fi[1]);
        const flexbee_real norm = fb_hypot(horizontal, fi[2]);
        flexbee_real t = norm;
        flexbee_real a = FB_ATAN2(horizontal, fi[2]);
        flexbee_real b = FB_ATAN2(fi[1], fi[0]);
        flexbee_real cos_b, sin_b;
        int clipped = 0, on_edge = 0, own_azimuth = 1;
        if (horizontal <= FB_STRAIGHT_TOLERANCE * t || t <= FB_NO_THRUST) { /* no direction of its own */
            b = previous != NULL ? FB_ATAN2(previous[3 * i + 1], previous[3 * i]) : 0;
            a = (fi[2] >= 0 || t <= FB_NO_THRUST) ? 0 : FB_PI;
            own_azimuth = 0;
        }
        if (a > FB_ALPHA_MAX) { /* outside the cone: its closest point */
            const flexbee_real along = FB_COS(a - FB_ALPHA_MAX);
            clipped = 1;
            t *= along > 0 ? along : 0;
            on_edge = t > FB_NO_THRUST;
            a = on_edge ? FB_ALPHA_MAX : 0;
        }
        if (t < FB_THRUST_MIN || t > FB_THRUST_MAX) {
            clipped = 1;
            t = fb_clip(t, FB_THRUST_MIN, FB_THRUST_MAX);
        }
        /* b = atan2(f_y, f_x): its cosine and sine are f_x and f_y over the horizontal force (round-off
         * apart; no trigonometric call: ~800 of a call's instructions on the Cortex-M4F) */
        cos_b = own_azimuth ? fi[0] / horizontal : FB_COS(b);
        sin_b = own_azimuth ? fi[1] / horizontal : FB_SIN(b);
        alpha[i] = a;
        beta[i] = b;
        omega[i] = FB_SQRT(t) / FB_SQRT_THRUST_COEFFICIENT;
        for (k = 0; k < 3; k++) /* bend tilt vector alpha (cos(beta + pi), sin(beta + pi)) */
            ropes[3 * i + k] = FB_NOZZLE_LENGTH + fb_rope_blocks[6 * i + 2 * k] * (-a * cos_b)
                               + fb_rope_blocks[6 * i + 2 * k + 1] * (-a * sin_b);
        if (clipped && (on_edge || a == 0)) { /* on the cone's edge, or straight */
            out[3 * i] = on_edge ? t * (FB_SIN_ALPHA_MAX * cos_b) : 0;
            out[3 * i + 1] = on_edge ? t * (FB_SIN_ALPHA_MAX * sin_b) : 0;
            out[3 * i + 2] = on_edge ? t * FB_COS_ALPHA_MAX : t;
        } else if (clipped) { /* only the thrust clipped: the same direction */
            const flexbee_real scale = t / norm;
            for (k = 0; k < 3; k++) out[3 * i + k] = fi[k] * scale;
        } else {
            for (k = 0; k < 3; k++) out[3 * i + k] = fi[k];
        }
        saturated |= clipped;
    }
    return saturated;
}

/* The requested forces (finite) to commands, as base.Allocator._allocate: the mixer, and the limit
 * violation = the larger of the requested forces' breach and the commands' breach. */
static void fb_command(const flexbee_real requested[12], const flexbee_real *previous, flexbee_real forces[12],
                      flexbee_real alpha[4], flexbee_real beta[4], flexbee_real omega[4], flexbee_real ropes[12]) {
    fb_last_limit_violation = fb_limit_violation(requested);
    if (fb_mix(requested, previous, forces, alpha, beta, omega, ropes)) {
        const flexbee_real commanded = fb_limit_violation(forces);
        if (commanded > fb_last_limit_violation) fb_last_limit_violation = commanded;
    }
}

#if FB_RATE_LIMITS
/* ---- rate limits (generated with --dt): qp_problem.AllocationQP.rate_box / nozzle_rate_half_widths ---- */
static flexbee_real fb_rate_lower[FB_N], fb_rate_upper[FB_N];
static int fb_rate_active = 0;

/* Largest breach of the QP's polytope rows and bounds (qp_problem.AllocationQP.violation). */
static flexbee_real fb_qp_violation(const flexbee_real f[12]) {
    flexbee_real breach = 0;
    int i, k;
    for (i = 0; i < FB_N; i++) {
        if (fb_lower[i] - f[i] > breach) breach = fb_lower[i] - f[i];
        if (f[i] - fb_upper[i] > breach) breach = f[i] - fb_upper[i];
    }
    for (i = 0; i < 4; i++)
        for (k = 0; k < FB_ROWS_PER_NOZZLE; k++) {
            const flexbee_real *row = fb_nozzle_rows + 3 * k;
            const flexbee_real v = row[0] * f[3 * i] + row[1] * f[3 * i + 1] + row[2] * f[3 * i + 2] - fb_nozzle_rhs[k];
            if (v > breach) breach = v;
        }
    return breach;
}

static flexbee_real fb_across(flexbee_real d) { return d * d < 1 ? FB_SQRT(1 - d * d) : 0; }

/* Whether every force of the box p + e, |e_k| <= r |d_k| + t sqrt(1 - d_k^2), keeps the thrust step and the turn. */
static int fb_rate_box_passes(const flexbee_real d[3], flexbee_real thrust, flexbee_real r, flexbee_real t) {
    flexbee_real delta[3], radial = 0, perp_sq = 0, perp, room;
    int k, c;
    for (k = 0; k < 3; k++) {
        const flexbee_real along = d[k] < 0 ? -d[k] : d[k];
        delta[k] = r * along + t * fb_across(d[k]);
        radial += delta[k] * along;
    }
    for (c = 0; c < 8; c++) { /* the box's corners */
        flexbee_real e_dot_d = 0, e_sq = 0;
        for (k = 0; k < 3; k++) {
            const flexbee_real e = ((c >> k) & 1) ? delta[k] : -delta[k];
            e_dot_d += e * d[k];
            e_sq += e * e;
        }
        if (e_sq - e_dot_d * e_dot_d > perp_sq) perp_sq = e_sq - e_dot_d * e_dot_d;
    }
    perp = FB_SQRT(perp_sq);
    room = thrust - radial;
    return room > 0 && perp <= room * FB_TAN_TURN && radial + perp * perp / (2 * room) <= FB_THRUST_STEP;
}

static void fb_rate_half_widths(const flexbee_real p[3], flexbee_real delta[3]) {
    const flexbee_real thrust = FB_SQRT(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    flexbee_real d[3], r, low = 0, high;
    int k, i;
    if (!(thrust > 0)) {
        delta[0] = delta[1] = delta[2] = 0;
        return;
    }
    for (k = 0; k < 3; k++) d[k] = p[k] / thrust;
    r = FB_RADIAL_SHARE * FB_THRUST_STEP < FB_ALONG_SHARE * thrust ? FB_RADIAL_SHARE * FB_THRUST_STEP
                                                                   : FB_ALONG_SHARE * thrust;
    for (i = 0; i < 60 && !fb_rate_box_passes(d, thrust, r, 0); i++) r *= (flexbee_real)0.5;
    high = thrust * FB_TAN_TURN;
    for (i = 0; i < FB_BISECTION_STEPS; i++) {
        const flexbee_real mid = (flexbee_real)0.5 * (low + high);
        if (fb_rate_box_passes(d, thrust, r, mid)) low = mid;
        else high = mid;
    }
    for (k = 0; k < 3; k++) delta[k] = r * (d[k] < 0 ? -d[k] : d[k]) + low * fb_across(d[k]);
}

/* This call's rate box: around previous when it is given and inside the QP's polytope, else none. */
static void fb_set_rate_box(const flexbee_real *previous) {
    int i, k;
    fb_rate_active = previous != NULL && fb_qp_violation(previous) <= FB_INSIDE_TOLERANCE;
    for (i = 0; i < 4; i++) {
        flexbee_real delta[3] = {0, 0, 0};
        if (fb_rate_active) fb_rate_half_widths(previous + 3 * i, delta);
        for (k = 0; k < 3; k++) {
            const int j = 3 * i + k;
            const flexbee_real lo = fb_rate_active ? previous[j] - delta[k] : fb_lower[j];
            const flexbee_real hi = fb_rate_active ? previous[j] + delta[k] : fb_upper[j];
            fb_rate_lower[j] = lo > fb_lower[j] ? lo : fb_lower[j];
            fb_rate_upper[j] = hi < fb_upper[j] ? hi : fb_upper[j];
        }
    }
}
#endif

static void fb_pseudo_inverse(const flexbee_real w[6], flexbee_real f[12]) {
    int i, j;
    for (i = 0; i < FB_N; i++) {
        flexbee_real sum = 0;
        for (j = 0; j < 6; j++) sum += fb_pinv[6 * i + j] * w[j];
        f[i] = sum;
    }
}

/* 1 when f satisfies the QP's polytope rows and box (qp_problem.AllocationQP.violation == 0). */
static int fb_inside_qp(const flexbee_real f[12]) {
    int i, k;
    for (i = 0; i < FB_N; i++)
        if (f[i] < fb_lower[i] || f[i] > fb_upper[i]) return 0;
#if FB_RATE_LIMITS
    for (i = 0; i < FB_N; i++)
        if (f[i] < fb_rate_lower[i] || f[i] > fb_rate_upper[i]) return 0;
#endif
    for (i = 0; i < 4; i++)
        for (k = 0; k < FB_ROWS_PER_NOZZLE; k++) {
            const flexbee_real *row = fb_nozzle_rows + 3 * k;
            if (row[0] * f[3 * i] + row[1] * f[3 * i + 1] + row[2] * f[3 * i + 2] - fb_nozzle_rhs[k] > 0) return 0;
        }
    return 1;
}

#if !FB_HIERARCHY
/* Pinv start (FB_PINV_START 1): the working set is, per nozzle, the LDP row the presolve's f = A+ w
 * violates most (FB_PINV_START_ROWS of them, scaled as DAQP scales it), and the thrust floor if f
 * breaches it. Rows of different nozzles act on different forces (Rinv keeps independence), so the set
 * is linearly independent unless a nozzle's rows are (DAQP then drops the dependent one). History-free;
 * measured against warm and cold in docs/codegen.md (fewer iterations than cold, more than warm on a walk). */
static void fb_pinv_working_set(const flexbee_real f[12]) {
    int i, k, r;
    for (i = 0; i < FB_NC; i++) ws_sense[i] = 0;
    for (i = 0; i < 4; i++) {
        int worst[FB_PINV_START_ROWS];
        c_float worst_violation[FB_PINV_START_ROWS];
        for (r = 0; r < FB_PINV_START_ROWS; r++) {
            worst[r] = -1;
            worst_violation[r] = 0;
        }
        for (k = 0; k < FB_ROWS_PER_NOZZLE; k++) {
            const flexbee_real *row = fb_nozzle_rows + 3 * k;
            const int ldp_row = i * FB_ROWS_PER_NOZZLE + k;
            c_float violation = fb_scaling[ldp_row] * (row[0] * f[3 * i] + row[1] * f[3 * i + 1]
                                                       + row[2] * f[3 * i + 2] - fb_nozzle_rhs[k]);
            int candidate = ldp_row;
            for (r = 0; r < FB_PINV_START_ROWS; r++) /* insertion into the short sorted list */
                if (violation > worst_violation[r]) {
                    const c_float v = worst_violation[r];
                    const int c = worst[r];
                    worst_violation[r] = violation;
                    worst[r] = candidate;
                    violation = v;
                    candidate = c;
                }
        }
        for (r = 0; r < FB_PINV_START_ROWS; r++)
            if (worst[r] >= 0) ws_sense[worst[r]] = DAQP_ACTIVE;
        if (f[3 * i + 2] < FB_THRUST_MIN) ws_sense[4 * FB_ROWS_PER_NOZZLE + i] = DAQP_ACTIVE;
    }
}

#endif

/* Warm start: the last solve's working set is kept only when every nozzle's unconstrained force A+ w
 * is within FB_WARM_RADIUS [N] of the last solve's, i.e. the demand moved less than about a facet of the
 * polytope. Farther, most of that working set is wrong and dropping it row by row costs more than
 * starting cold (docs/codegen.md: the box and walk iterations). Records this solve's A+ w. */
static flexbee_real fb_last_pinv_forces[FB_N];
static int fb_have_last = 0;

static int fb_near_last_solve(const flexbee_real pinv_forces[12]) {
    int i, near = fb_have_last;
    for (i = 0; i < FB_N; i++) {
        const flexbee_real change = pinv_forces[i] - fb_last_pinv_forces[i];
        if (change > FB_WARM_RADIUS || change < -FB_WARM_RADIUS) near = 0;
        fb_last_pinv_forces[i] = pinv_forces[i];
    }
    fb_have_last = 1;
    return near;
}

void flexbee_alloc_reset(void) {
    int row;
    fb_have_last = 0;
    for (row = 0; row < FB_NC; row++) ws_sense[row] = 0;
}

/* DAQP's iterate and counters cleared for a new solve (the working set in ws_sense is kept: a warm start) */
static void fb_fresh_workspace(void) {
    int i;
    for (i = 0; i < FB_N; i++) {
        ws_u[i] = 0;
        ws_prox_mask[i] = 0;
    }
    reset_daqp_workspace(&fb_work);
    fb_flipped = 0;
    fb_work.state = 0;
    fb_work.n_prox = 0;
    fb_work.soft_slack = 0;
}

#if !FB_HIERARCHY
/* The QP by DAQP. Cold start (FB_WARM_START 0): the same answer for the same demand whatever came
 * before. Warm start (1): from the last solve's working set when the demand is near it (above), fewer
 * iterations for a controller's consecutive demands; the optimum is unique (P is positive definite),
 * so only round-off depends on the history. pinv_forces (A+ w, read only before f is written, so it
 * may be f) seeds the pinv start and the nearness test. */
static int fb_solve_qp(const flexbee_real wrench[6], const flexbee_real pinv_forces[12], flexbee_real f[12]) {
    int i, j, row, exitflag;
    c_float w[6], projection[FB_FACETS];
    for (j = 0; j < 6; j++) w[j] = (c_float)wrench[j];
    for (i = 0; i < FB_N; i++) {
        c_float sum = 0;
        for (j = 0; j < 6; j++) sum += fb_V[6 * i + j] * w[j];
        ws_v[i] = sum;
    }
    /* d = scaling * b + M v = scaling * (b + C y), y = Rinv v (M = diag(scaling) C Rinv, C block
     * diagonal in the sector form of structured_m.h: two products a row); b repeats per nozzle (the
     * groups' right-hand sides), then the four thrust floors FB_FLOOR_RHS = -T_min */
    fb_rinv_times(ws_v, fb_scan_y);
    for (i = 0, row = 0; i < 4; i++) {
        const c_float *y = fb_scan_y + 3 * i;
        int g;
        for (j = 0; j < FB_FACETS; j++)
            projection[j] = fb_facet_directions[2 * j] * y[0] + fb_facet_directions[2 * j + 1] * y[1];
        for (g = 0; g < FB_ROW_GROUPS; g++)
            for (j = 0; j < FB_FACETS; j++, row++)
                ws_dupper[row] = fb_scaling[row]
                                 * (fb_group_rhs[g] + fb_group_radial[g] * projection[j] + fb_group_vertical[g] * y[2]);
    }
    for (i = 0; i < 4; i++, row++)
        ws_dupper[row] = fb_scaling[row] * (FB_FLOOR_RHS - fb_scan_y[3 * i + 2]);
#if FB_RATE_LIMITS
    { /* the rate rows e_k after the hard rows: lower <= f_k <= upper, i.e. s (bound + y_k) on M u */
        static int lower_ready = 0;
        if (!lower_ready) {
            for (i = 0; i < FB_NC_HARD; i++) ws_dlower[i] = -DAQP_INF;
            lower_ready = 1;
        }
        for (i = 0; i < FB_N; i++, row++) {
            ws_dupper[row] = fb_rate_active ? fb_scaling[row] * ((c_float)fb_rate_upper[i] + fb_scan_y[i]) : DAQP_INF;
            ws_dlower[row] = fb_rate_active ? fb_scaling[row] * ((c_float)fb_rate_lower[i] + fb_scan_y[i]) : -DAQP_INF;
        }
    }
#endif
    if (!(FB_WARM_START && fb_near_last_solve(pinv_forces)))
        for (row = 0; row < FB_NC; row++) ws_sense[row] = 0;
    if (FB_PINV_START) fb_pinv_working_set(pinv_forces);
    fb_fresh_workspace();
    fb_ws_full = 0;
    /* warm start: the working set of the last solve (its constraints are still marked active in sense) */
    if ((FB_WARM_START || FB_PINV_START) && daqp_activate_constraints(&fb_work) != 1) {
        for (i = 0; i < FB_NC; i++) ws_sense[i] = 0;
        reset_daqp_workspace(&fb_work);
    }
    exitflag = daqp_ldp(&fb_work);
    fb_last_iterations = fb_work.iterations;
    if (exitflag != DAQP_EXIT_OPTIMAL || fb_ws_full) {
        for (i = 0; i < FB_NC; i++) ws_sense[i] = 0; /* start the next solve cold */
        return 0;
    }
    ldp2qp_solution(&fb_work);
    for (i = 0; i < FB_N; i++) f[i] = (flexbee_real)fb_work.x[i];
    return fb_all_finite(f, FB_N);
}

#define FB_SOLVE fb_solve_qp
#endif

#if FB_HIERARCHY
/* The levels of qp_hierarchy.PriorityHierarchy.solve on the static workspace: level k's wrench rows
 * (moments, then Fz, then Fx/Fy; unit rows, targets fb_wrench_scale * w) soft, the polytope and the
 * thrust floors hard, the earlier levels held within FB_SLAB of what they achieved. H = I and q = 0,
 * so the LDP's u is f itself. Each level starts from the last one's working set or, when the demand
 * is near the last call's (as the weighted solve's warm start), from the hard rows the same level
 * ended with in the last call. */
static int fb_level_rows[FB_LEVELS][FB_WS_MAX], fb_level_count[FB_LEVELS], fb_level_memory = 0;

/* The hard rows' bounds (once: they do not depend on the demand) and the wrench rows' targets. */
static void fb_set_level_bounds(const flexbee_real wrench[6]) {
    static int bounds_ready = 0;
    int i, row;
    if (!bounds_ready) {
        for (row = 0; row < FB_NC_HARD; row++) {
            ws_dupper[row] = fb_hard_upper[row];
            ws_dlower[row] = -DAQP_INF;
        }
        for (i = 0; i < FB_N; i++) ws_v[i] = fb_scan_y[i] = 0;
        bounds_ready = 1;
    }
    for (i = 0; i < 6; i++) {
        row = FB_NC_HARD + i;
        ws_dupper[row] = ws_dlower[row] = fb_wrench_scale[i] * (c_float)wrench[fb_level_order[i]];
    }
}

/* Hold the level where it got to, within slab (met exactly or not: an equality held exactly made the
 * next level's LDP infeasible in round-off at degenerate vertices); its rows hard from now on. */
static void fb_hold_level(int start, int end, c_float slab) {
    int row, i;
    for (row = start; row < end; row++) {
        const c_float *m = fb_wrench_rows + FB_N * (row - FB_NC_HARD);
        c_float achieved = 0;
        for (i = 0; i < FB_N; i++) achieved += m[i] * ws_u[i];
        ws_dupper[row] = achieved + slab;
        ws_dlower[row] = achieved - slab;
        ws_sense[row] &= ~DAQP_SOFT;
    }
}

/* The call's answer f = Rinv (u - v) = u when every level finished (DAQP's exit flag), else 0 and a
 * cold start for the next call. */
static int fb_levels_answer(int exitflag, int iterations, flexbee_real f[12]) {
    int i, row;
    fb_work.m = FB_NC;
    fb_last_iterations = iterations;
    fb_level_memory = exitflag == DAQP_EXIT_OPTIMAL || exitflag == DAQP_EXIT_SOFT_OPTIMAL;
    if (!fb_level_memory) {
        for (row = 0; row < FB_NC; row++) ws_sense[row] = 0; /* start the next solve cold */
        return 0;
    }
    for (i = 0; i < FB_N; i++) f[i] = (flexbee_real)ws_u[i];
    return fb_all_finite(f, FB_N);
}

#if !FB_EXACT_LEVELS
/* One LDP of a level on the rows up to fb_work.m, from the working set marked in ws_sense. */
static int fb_level_ldp(int *iterations) {
    int row, exitflag;
    fb_fresh_workspace();
    if (daqp_activate_constraints(&fb_work) != 1) {
        for (row = 0; row < fb_work.m; row++) ws_sense[row] &= DAQP_SOFT;
        reset_daqp_workspace(&fb_work);
    }
    exitflag = daqp_ldp(&fb_work);
    *iterations += fb_work.iterations;
    return exitflag;
}

static int fb_solve_hierarchy(const flexbee_real wrench[6], const flexbee_real pinv_forces[12], flexbee_real f[12]) {
    int i, row, level, start, end = FB_NC_HARD, exitflag = DAQP_EXIT_OPTIMAL, iterations = 0, near;
    fb_set_level_bounds(wrench);
    near = FB_WARM_START && fb_near_last_solve(pinv_forces) && fb_level_memory;
    fb_ws_full = 0;
    for (row = 0; row < FB_NC; row++) ws_sense[row] = 0; /* the wrench rows start inactive */
    for (level = 0; level < FB_LEVELS; level++) {
        start = end;
        end += fb_level_sizes[level];
        if (near) { /* this level's hard rows as the last call's same level ended (a controller's demands) */
            for (row = 0; row < FB_NC_HARD; row++) ws_sense[row] = 0;
            for (i = 0; i < fb_level_count[level]; i++) ws_sense[fb_level_rows[level][i]] = DAQP_ACTIVE;
        }
        fb_work.m = end;
        for (row = start; row < end; row++) ws_sense[row] |= DAQP_SOFT;
        exitflag = fb_level_ldp(&iterations);
        if (fb_ws_full || (exitflag != DAQP_EXIT_OPTIMAL && exitflag != DAQP_EXIT_SOFT_OPTIMAL)) {
            exitflag = DAQP_EXIT_ITERLIMIT; /* no answer of this level: the call falls back */
            break;
        }
        fb_level_count[level] = 0; /* remember this level's hard rows for the next call */
        for (i = 0; i < fb_work.n_active; i++)
            if (ws_WS[i] < FB_NC_HARD) fb_level_rows[level][fb_level_count[level]++] = ws_WS[i];
        fb_hold_level(start, end, FB_SLAB);
    }
    return fb_levels_answer(exitflag, iterations, f);
}
#define FB_SOLVE fb_solve_hierarchy

#else /* FB_EXACT_LEVELS */
#ifndef FB_SHORTCUT_ITERATIONS /* the shortcut's LDPs end here (then the one a level up, or level by level) */
#define FB_SHORTCUT_ITERATIONS 45 /* 35 cut right guesses of 36-39 iterations short: box max 417 080 -> 392 080 */
#endif
#ifndef FB_COLD_WRENCH_START
#define FB_COLD_WRENCH_START 1
#endif
#ifndef FB_SHORTCUT_LADDER /* a failed far shortcut tries the one a level up before going level by level
                            * (0: level by level at once; M4F box max 417 440 against 392 080) */
#define FB_SHORTCUT_LADDER 1
#endif
#ifndef FB_PASSES_FIRST /* an uncertified soft-first level runs its regular near-miss passes before the hard
                         * attempt, whose smaller rho makes the certificates stronger (0: after; box median
                         * 100 720 against 99 320) */
#define FB_PASSES_FIRST 1
#endif
#ifndef FB_COLD_GUESS /* 0: a far call solves the levels one by one (the measured alternative) */
#define FB_COLD_GUESS 1
#endif
static int fb_level_soft[FB_LEVELS]; /* whether the last call's level could not be met */

/* |A_k u - t_k|^2 over the level's rows (their targets in ws_dupper while they are soft) */
static c_float fb_level_miss_sq(int start, int end) {
    c_float miss_sq = 0;
    int row, i;
    for (row = start; row < end; row++) {
        const c_float *m = fb_wrench_rows + FB_N * (row - FB_NC_HARD);
        c_float miss = -ws_dupper[row];
        for (i = 0; i < FB_N; i++) miss += m[i] * ws_u[i];
        miss_sq += miss * miss;
    }
    return miss_sq;
}

/* rho of a level's next soft solve (qp_hierarchy near_miss_rho): gain |miss|, within [FB_RHO_MIN, top] */
static c_float fb_near_miss_rho(int start, int end, c_float gain, c_float top) {
    c_float shrunk = gain * FB_C_SQRT(fb_level_miss_sq(start, end));
    if (shrunk < FB_RHO_MIN) shrunk = FB_RHO_MIN;
    return shrunk > top ? top : shrunk;
}

/* Whether the level's miss, in the wrench's own units, is within FB_NEAR_MISS_REACH x the tolerance of an
 * ok (FB_ATTAINED_TOLERANCE x max(|w|, 1)) of being met (qp_hierarchy within_reach) */
static int fb_within_reach(int start, int end, const flexbee_real wrench[6]) {
    c_float miss_sq = 0, wrench_sq = 0, reach = (c_float)(FB_NEAR_MISS_REACH * FB_ATTAINED_TOLERANCE);
    int row, i;
    if (!(FB_NEAR_MISS_REACH > 0)) return 0;
    for (i = 0; i < 6; i++) wrench_sq += (c_float)wrench[i] * (c_float)wrench[i];
    for (row = start; row < end; row++) {
        const c_float *m = fb_wrench_rows + FB_N * (row - FB_NC_HARD);
        c_float miss = -ws_dupper[row];
        for (i = 0; i < FB_N; i++) miss += m[i] * ws_u[i];
        miss /= fb_wrench_scale[row - FB_NC_HARD];
        miss_sq += miss * miss;
    }
    if (wrench_sq > 1) reach *= FB_C_SQRT(wrench_sq);
    return miss_sq <= reach * reach;
}

/* The level's first rho (qp_hierarchy level_rho): FB_SOFT_RHO, times |targets| / FB_DEMAND_SCALE
 * beyond it (a capped demand of 100 x anything attainable: multipliers ~|miss| / rho stay in float's reach). */
static c_float fb_level_rho(int start, int end) {
    c_float targets_sq = 0, norm;
    int row;
    for (row = start; row < end; row++) targets_sq += ws_dupper[row] * ws_dupper[row];
    norm = FB_C_SQRT(targets_sq);
    return norm > FB_DEMAND_SCALE ? FB_SOFT_RHO * (norm / FB_DEMAND_SCALE) : FB_SOFT_RHO;
}

/* After the soft LDP of a level (rho = fb_level_rho): 1 when its miss proves that no force in the
 * polytope meets the level: a force f_h that met it would give the soft objective
 * 1/2 |f_h|^2 >= 1/2 |u|^2 + |miss|^2 / (2 rho), and |f_h|^2 <= 4 T_max^2 (FB_FORCE_NORM_MAX_SQ), so
 * |miss|^2 > rho (4 T_max^2 - |u|^2) cannot happen then (margin 1 %; measured on 800 box and walk
 * demands: 396 of 674 levels that cannot be met certified, none that can). */
static int fb_cannot_be_met(int start, int end, c_float rho) {
    c_float u_sq = 0;
    int i;
    for (i = 0; i < FB_N; i++) u_sq += ws_u[i] * ws_u[i];
    return fb_level_miss_sq(start, end) > (c_float)1.01 * rho * (FB_FORCE_NORM_MAX_SQ - u_sq);
}

/* The largest c . f over one nozzle's polytope is at most over its true set {|f| <= T_max, tilt <= alpha_max}
 * (the polytope is inscribed: checked by LPs in 3000 directions, three polytopes): T_max |c| when c is
 * within the tilt cone, else T_max (c_z cos alpha_max + |c_xy| sin alpha_max), or 0 past the apex. */
static c_float fb_nozzle_support(const c_float c[3]) {
    const c_float horizontal = FB_C_SQRT(c[0] * c[0] + c[1] * c[1]);
    const c_float norm = FB_C_SQRT(horizontal * horizontal + c[2] * c[2]);
    const c_float edge = c[2] * (c_float)FB_COS_ALPHA_MAX + horizontal * (c_float)FB_SIN_ALPHA_MAX;
    if (c[2] >= norm * (c_float)FB_COS_ALPHA_MAX) return (c_float)FB_THRUST_MAX * norm;
    return edge > 0 ? (c_float)FB_THRUST_MAX * edge : 0;
}

/* fb_nozzle_support of -c (*minus) and of c (*plus), their norms formed once */
static void fb_nozzle_support_pair(const c_float c[3], c_float *minus, c_float *plus) {
    const c_float horizontal = FB_C_SQRT(c[0] * c[0] + c[1] * c[1]);
    const c_float norm = FB_C_SQRT(horizontal * horizontal + c[2] * c[2]);
    const c_float edge_minus = -c[2] * (c_float)FB_COS_ALPHA_MAX + horizontal * (c_float)FB_SIN_ALPHA_MAX;
    const c_float edge_plus = c[2] * (c_float)FB_COS_ALPHA_MAX + horizontal * (c_float)FB_SIN_ALPHA_MAX;
    *minus = -c[2] >= norm * (c_float)FB_COS_ALPHA_MAX ? (c_float)FB_THRUST_MAX * norm
                                                       : (edge_minus > 0 ? (c_float)FB_THRUST_MAX * edge_minus : 0);
    *plus = c[2] >= norm * (c_float)FB_COS_ALPHA_MAX ? (c_float)FB_THRUST_MAX * norm
                                                     : (edge_plus > 0 ? (c_float)FB_THRUST_MAX * edge_plus : 0);
}

/* After the soft LDP of a level: 1 when a Farkas certificate from its multipliers proves that no force
 * meets the level with the levels above held in their slabs. For any multipliers y of the wrench rows
 * and c = sum_r y_r a_r, a force that met them would have c . f <= sum over the level's rows of y_r t_r
 * plus, over the held rows, the larger of y_r lo_r and y_r hi_r; and c . f >= -sum_i support_i(-c_i) for
 * every force in the polytopes. So if the latter exceeds the former (with a round-off margin), none
 * does. Tried with y = +-lambda of the soft LDP (any y is a valid test). */
static int fb_farkas_cannot_be_met(int start, int end) {
    int sign, i, k;
    /* c of y = -lambda; that of y = +lambda is exactly its negative (a sign flip rounds alike), and the
     * supports of -c and c share their norms: both tests from one c and one pair of square roots a
     * nozzle (the same numbers as forming each) */
    c_float c[FB_N], support_minus[4], support_plus[4];
    for (k = 0; k < FB_N; k++) c[k] = 0;
    for (i = 0; i < fb_work.n_active; i++) {
        const int row = ws_WS[i];
        const c_float y = -ws_lam_star[i];
        if (row < FB_NC_HARD || row >= end) continue;
        for (k = 0; k < FB_N; k++) c[k] += y * fb_wrench_rows[FB_N * (row - FB_NC_HARD) + k];
    }
    for (i = 0; i < 4; i++) fb_nozzle_support_pair(c + 3 * i, &support_minus[i], &support_plus[i]);
    for (sign = -1; sign <= 1; sign += 2) {
        c_float bound = 0, least = 0, size = 0;
        for (i = 0; i < fb_work.n_active; i++) {
            const int row = ws_WS[i];
            c_float y;
            if (row < FB_NC_HARD || row >= end) continue;
            y = sign * ws_lam_star[i];
            bound += row >= start ? y * ws_dupper[row] : (y > 0 ? y * ws_dupper[row] : y * ws_dlower[row]);
            size += (y > 0 ? y : -y) * ((c_float)(4 * FB_THRUST_MAX) + (ws_dupper[row] > 0 ? ws_dupper[row] : -ws_dupper[row]));
        }
        for (i = 0; i < 4; i++) least -= sign < 0 ? support_minus[i] : support_plus[i];
        if (size > 0 && least > bound + (c_float)1e-4 * size) return 1;
    }
    return 0;
}

/* Before a far call's shortcut: 1 when the targets t of the wrench rows up to end cannot be met
 * together, by the test of fb_farkas_cannot_be_met with y = the targets of the rows before the last
 * (the moments) and y_last = t_last + k |t_before| for k = 0, -1, -2 (FB_TARGETS_OFFSETS): a force
 * meeting them within the shortcut's slab has c . f >= sum_r y_r t_r - sum_r |y_r| FB_MET_SLAB
 * (c = sum_r y_r a_r), and every force of the polytopes c . f <= sum_i support_i(c_i). y = t alone misses
 * the demands whose Fz is too small for their moments (the moments need thrust the Fz target does not
 * leave; Fz's multiplier below its target shows it): on the counters' box set y = t certified 12 far
 * calls, the three 56, and the shortcuts that failed went from 57 to 4 (each further k costs ~350
 * instructions a far call; k = 1, 2, 4, -4, -8 certified none more). Its margin (1e-4 of the terms) also covers a level met and then held
 * within FB_MET_SLAB of what it achieved (the level-by-level path). */
#ifndef FB_TARGETS_OFFSETS /* 1..3: how many of the offsets k the test tries */
#define FB_TARGETS_OFFSETS 3
#endif
static int fb_targets_cannot_be_met(int end) {
    static const c_float offsets[3] = {0, -1, -2};
    const int last = end - 1;
    const c_float *last_row = fb_wrench_rows + FB_N * (last - FB_NC_HARD);
    const c_float t_last = ws_dupper[last], t_last_size = t_last > 0 ? t_last : -t_last;
    c_float before[FB_N], before_sq = 0, before_slack = 0, before_norm;
    int row, i, k, trial;
    for (k = 0; k < FB_N; k++) before[k] = 0;
    for (row = FB_NC_HARD; row < last; row++) {
        const c_float y = ws_dupper[row], size = y > 0 ? y : -y;
        for (k = 0; k < FB_N; k++) before[k] += y * fb_wrench_rows[FB_N * (row - FB_NC_HARD) + k];
        before_sq += y * y;
        before_slack += size * (FB_MET_SLAB + (c_float)1e-4 * ((c_float)(4 * FB_THRUST_MAX) + size));
    }
    before_norm = FB_C_SQRT(before_sq);
    for (trial = 0; trial < FB_TARGETS_OFFSETS; trial++) {
        const c_float y = t_last + offsets[trial] * before_norm, size = y > 0 ? y : -y;
        const c_float bound = before_sq + y * t_last;
        const c_float slack = before_slack + size * (FB_MET_SLAB + (c_float)1e-4 * ((c_float)(4 * FB_THRUST_MAX) + t_last_size));
        c_float c[FB_N], most = 0;
        for (k = 0; k < FB_N; k++) c[k] = before[k] + y * last_row[k];
        for (i = 0; i < 4; i++) most += fb_nozzle_support(c + 3 * i);
        if (bound > 0 && most < bound - slack) return 1;
    }
    return 0;
}

/* The start of the next LDP as a list of rows (their sides in ws_sense): the working set is
 * activated from it (daqp_activate_listed, the fourth patch) instead of from a scan of all rows'
 * flags, and the flags are cleared row by row instead of all of them (fb_clear_sense). */
static int fb_start_rows[FB_WS_MAX], fb_start_count = 0;

/* The working set after an LDP as a list, row | DAQP_LOWER << 16 (the side of a two-sided row) */
static int fb_save_ws(int *list) {
    int i;
    for (i = 0; i < fb_work.n_active; i++) list[i] = ws_WS[i] | ((ws_sense[ws_WS[i]] & DAQP_LOWER) << 16);
    return fb_work.n_active;
}

/* Every row's flags cleared, and an empty working set: only the rows that can hold a flag are touched
 * (the last LDP's working set, the last start and the wrench rows; a row DAQP removed keeps its stale
 * DAQP_LOWER bit, which DAQP sets again whenever it adds the row). */
static void fb_clear_sense(void) {
    int i;
    for (i = 0; i < fb_work.n_active; i++) ws_sense[ws_WS[i]] = 0;
    for (i = 0; i < fb_start_count; i++) ws_sense[fb_start_rows[i]] = 0;
    for (i = FB_NC_HARD; i < FB_NC; i++) ws_sense[i] = 0;
    fb_start_count = 0;
    fb_work.n_active = 0;
}

/* The next LDP starts from the rows of list up to end (fb_save_ws's form), each on its side; the
 * level's rows (from start) are soft or hard by flags (DAQP_SOFT or 0). */
static void fb_mark_ws(const int *list, int count, int start, int end, int flags) {
    int row, i;
    fb_clear_sense();
    for (row = start; row < end; row++) ws_sense[row] = flags;
    for (i = 0; i < count; i++) {
        row = list[i] & 0xFFFF;
        if (row >= end || fb_start_count >= FB_WS_MAX) continue; /* the working set's capacity */
        ws_sense[row] |= DAQP_ACTIVE | (list[i] >> 16);
        fb_start_rows[fb_start_count++] = row;
    }
}

/* What fb_work's L and D factor: its working set's M M' plus rho on the diagonal of the rows from
 * fb_factored_start (soft; rows below it hard), as the last LDP left them; fb_ws_factored = 0 after a
 * soft answer's working set was put back without its factorisation (below). */
static int fb_ws_factored = 0, fb_factored_start = 0;
static c_float fb_factored_rho = 0;

static int fb_rho_update(int old_start, c_float old_rho, int new_start, c_float new_rho);

/* The start's factorisation by blocks (on unless built with -DFB_BLOCK_START=0: row by row, as the
 * core adds rows; tests/test_codegen_levels.py compares the two): the wrench rows' LDL' copied
 * (fb_wrench_block_start), a restart whose rows' rho changed updated (fb_level_ldp_again) */
#ifndef FB_BLOCK_START
#define FB_BLOCK_START 1
#endif

#if FB_WRENCH_BLOCK_START && FB_BLOCK_START
/* A start that begins with wrench rows in their order (a far call's: FB_NC_HARD, FB_NC_HARD + 1, ..):
 * their LDL' is a constant of the geometry, formed when generating as the core forms it row by row
 * (fb_wrench_L, fb_wrench_D: the same numbers), then rho added on the soft ones (fb_rho_update).
 * Returns how many rows of the start it factored (0: none, the core adds them). */
static int fb_wrench_block_start(int soft_start) {
    int count = 0, i;
    while (count < fb_start_count && count < 6 && fb_start_rows[count] == FB_NC_HARD + count) count++;
    if (count < 2) return 0;
    for (i = 0; i < DAQP_ARSUM(count); i++) ws_L[i] = fb_wrench_L[i];
    for (i = 0; i < count; i++) {
        ws_D[i] = fb_wrench_D[i];
        ws_WS[i] = FB_NC_HARD + i;
    }
    fb_work.n_active = count;
    if (!fb_rho_update(FB_NC, 0, soft_start, fb_settings.rho_soft)) count = 0;
    fb_work.n_active = 0;
    return count;
}
#endif

/* One LDP of a level on the rows up to fb_work.m, from the start fb_mark_ws marked; the first `kept`
 * rows of the start are the working set's first rows already, with their factorisation (otherwise a
 * start beginning with wrench rows copies their factorisation: fb_wrench_block_start). */
static int fb_level_ldp_from(int kept, int soft_start, int *iterations) {
    int exitflag, i;
    fb_fresh_workspace();
#if FB_WRENCH_BLOCK_START && FB_BLOCK_START
    if (kept == 0) kept = fb_wrench_block_start(soft_start);
#endif
    for (i = 0; i < kept; i++) ws_lam[i] = ws_sense[ws_WS[i]] & DAQP_LOWER ? -1 : 1; /* as daqp_activate_listed */
    fb_work.n_active = kept;
    daqp_activate_listed(&fb_work, fb_start_rows + kept, fb_start_count - kept);
    exitflag = daqp_ldp(&fb_work);
    fb_ws_factored = 1;
    fb_factored_start = soft_start;
    fb_factored_rho = fb_settings.rho_soft;
    *iterations += fb_work.iterations;
    return exitflag;
}

/* (the level's rows from start soft when flags is DAQP_SOFT, else none) */
static int fb_level_ldp_marked(int start, int flags, int *iterations) {
    return fb_level_ldp_from(0, flags == DAQP_SOFT ? start : FB_NC, iterations);
}

/* The working set's LDL' after the rows' rho changed: from old_rho on the rows from old_start (the
 * factorisation's) to new_rho on the rows from new_start, one rank-one change delta e_s e_s' per row s
 * whose rho changed (Gill et al.'s method C1, as daqp_update_LDL_remove), which changes the rows of L
 * and D from s on only. Returns 0 if a pivot fell below DAQP's pivot tolerance (rows from the first
 * changed one are then to be factored again, with DAQP's pivoting). */
static int fb_rho_update(int old_start, c_float old_rho, int new_start, c_float new_rho) {
    int s, j, r;
    const int k = fb_work.n_active;
    c_float w[FB_WS_MAX];
    for (s = 0; s < k; s++) {
        c_float alpha = (ws_WS[s] >= new_start ? new_rho : 0) - (ws_WS[s] >= old_start ? old_rho : 0);
        if (alpha == 0) continue;
        for (r = s + 1; r < k; r++) w[r] = 0;
        w[s] = 1;
        for (j = s; j < k; j++) {
            const c_float p = w[j], dbar = ws_D[j] + alpha * p * p;
            c_float beta;
            if (dbar < FB_PIVOT_TOL) return 0;
            beta = p * alpha / dbar;
            alpha = ws_D[j] * alpha / dbar;
            ws_D[j] = dbar;
            for (r = j + 1; r < k; r++) {
                c_float *l = ws_L + DAQP_ARSUM(r) + j;
                w[r] -= p * *l;
                *l += beta * w[r];
            }
        }
    }
    return 1;
}

/* The same from the working set as it is: restarted from its list, the level's rows (from start) soft
 * at fb_settings.rho_soft (flags DAQP_SOFT: the near-miss passes) or hard (flags 0: the hard attempt
 * after a soft LDP). The rows are the same and only their rho changed, so the factorisation is updated
 * (fb_rho_update) instead of formed again row by row; if that fails, the rows before the first one
 * whose rho changed are kept and the rest activated again in the same order. The same start and, up
 * to round-off, the same LDL'. */
static int fb_level_ldp_again(int start, int end, int flags, int *iterations) {
    int list[FB_WS_MAX], kept = 0;
    const int count = fb_save_ws(list), soft_start = flags == DAQP_SOFT ? start : FB_NC;
    const int first_changed = soft_start < fb_factored_start ? soft_start : fb_factored_start;
    const int factored = FB_BLOCK_START && fb_ws_factored && fb_work.sing_ind == DAQP_EMPTY_IND;
    fb_mark_ws(list, count, start, end, flags);
    if (factored && fb_start_count == count) { /* (else a row beyond end or the capacity: another start) */
        while (kept < count && (list[kept] & 0xFFFF) < first_changed) kept++;
        fb_work.n_active = count;
        if ((flags == DAQP_SOFT || count <= FB_N) /* (more hard rows than forces: singular) */
            && fb_rho_update(fb_factored_start, fb_factored_rho, soft_start, fb_settings.rho_soft))
            kept = count;
    }
    return fb_level_ldp_from(kept, soft_start, iterations);
}

/* The same, continuing from the last level's factorisation: after a level met by hard rows only its
 * rows' bounds change (held within the slab) and rows are added, so the working set's LDL' stands
 * (box median 336 k -> 303 k instructions on the M4F, walk 265 k -> 253 k; the same answers). */
static int fb_level_continue(int *iterations) {
    int exitflag;
    fb_work.reuse_ind = 0; /* the cached forward substitution holds the old bounds */
    fb_flipped = 0;
    exitflag = daqp_ldp(&fb_work);
    fb_ws_factored = 1;
    fb_factored_start = FB_NC; /* (a continued level is hard) */
    fb_factored_rho = fb_settings.rho_soft;
    *iterations += fb_work.iterations;
    return exitflag;
}

/* A level that could not be met, missed by little: again with rho shrunk with the miss (qp_hierarchy
 * near_miss_rho), from the working set it ended with; within reach of being met, a few more at a smaller
 * gain (qp_hierarchy within_reach). Returns the last exit flag; *rho_last: the rho of the last solve. */
#define FB_PASSES_REGULAR 1
#define FB_PASSES_FINE 2
static int fb_near_miss_passes(int start, int end, c_float first_rho, const flexbee_real wrench[6], int exitflag,
                               int *iterations, c_float *rho_last, int stages) {
    int passes = stages & FB_PASSES_REGULAR ? FB_NEAR_MISS_PASSES : 0, fine = 0;
    c_float rho = stages & FB_PASSES_REGULAR ? first_rho : *rho_last, gain = FB_NEAR_MISS_GAIN;
    while (!fb_ws_full && (exitflag == DAQP_EXIT_OPTIMAL || exitflag == DAQP_EXIT_SOFT_OPTIMAL)) {
        c_float shrunk = fb_near_miss_rho(start, end, gain, first_rho);
        if (passes == 0 || shrunk >= FB_NEAR_MISS_STEP * rho) {
            if (fine || !(stages & FB_PASSES_FINE) || end < FB_NC || !fb_within_reach(start, end, wrench)) break;
            passes = FB_NEAR_MISS_FINE_PASSES;
            gain = FB_NEAR_MISS_FINE_GAIN;
            fine = 1;
            shrunk = fb_near_miss_rho(start, end, gain, first_rho);
            if (shrunk >= FB_NEAR_MISS_STEP * rho) break;
        }
        passes--;
        rho = shrunk;
        fb_settings.rho_soft = rho;
        exitflag = fb_level_ldp_again(start, end, DAQP_SOFT, iterations);
    }
    *rho_last = rho;
    return exitflag;
}

/* The level a call starts at (the shortcut of fb_solve_levels): for a near call the last call's first
 * level that could not be met, or its last level when it met them all; a far call guesses that only
 * the last level cannot be met (FB_COLD_GUESS: on the counters' box set 164 of 260 QP calls). The
 * levels below it are then held at their targets within FB_MET_SLAB, as each would be after its own
 * hard LDP, and it is solved soft first (as guessed) or hard. */
static int fb_shortcut_level(int near) {
    int level = 0;
    if (!near) return FB_COLD_GUESS ? FB_LEVELS - 1 : 0;
    while (level < FB_LEVELS - 1 && !fb_level_soft[level]) level++;
    return level;
}

static int fb_solve_levels(const flexbee_real wrench[6], const flexbee_real pinv_forces[12], flexbee_real f[12]) {
    int i, row, level, start, end, exitflag = DAQP_EXIT_OPTIMAL, iterations = 0, near, soft, keep, first;
    int shortcut = 0, guess; /* 1 while the call's first LDP skips levels (fb_shortcut_level), 2 after */
    int known_unmet = -1; /* the level that cannot be met if the ones above it are (the shortcut failed) */
    int soft_now[FB_LEVELS]; /* whether this call's level could not be met */
    int level_start[FB_WS_MAX + 6], level_start_count, soft_first;
    int passes_done; /* the near-miss passes of this level ran before its hard attempt (FB_PASSES_FIRST) */
    c_float first_rho, rho_last = 0;
    fb_set_level_bounds(wrench);
    near = FB_WARM_START && fb_near_last_solve(pinv_forces) && fb_level_memory;
    fb_ws_full = 0;
    guess = fb_shortcut_level(near);
    if (!near && guess == FB_LEVELS - 1 && fb_targets_cannot_be_met(FB_NC - fb_level_sizes[FB_LEVELS - 1])) {
        /* the far guess would fail (levels 1-2 cannot be met together; the box set: 'levels' in
         * docs/codegen.md): level 2 soft if level 1 is met, from the shortcut a level up (or level by level) */
        guess = FB_SHORTCUT_LADDER ? FB_LEVELS - 2 : 0;
        known_unmet = FB_LEVELS - 2;
    }
    for (;;) { /* the shortcut, then (FB_SHORTCUT_LADDER) the one a level up, then level by level */
        fb_clear_sense(); /* the wrench rows start inactive */
        end = FB_NC_HARD;
        level = 0;
        first = guess;
        shortcut = first > 0 ? 0 : 2;
        if (first > 0) {
            for (; level < first; level++) {
                start = end;
                end += fb_level_sizes[level];
                for (row = start; row < end; row++) {
                    ws_dupper[row] += FB_MET_SLAB;
                    ws_dlower[row] -= FB_MET_SLAB;
                }
                soft_now[level] = 0;
            }
            shortcut = 1;
        }
        for (; level < FB_LEVELS; level++) {
            start = end;
            end += fb_level_sizes[level];
            /* the start: after a level met by hard rows its factorisation (keep; not for the shortcut's
             * LDP, which has none); else, when the demand is near the last call's, the working set this
             * level ended with in the last call (a controller's demands); else the last level's */
            keep = level > 0 && !soft_now[level - 1] && shortcut != 1;
            if (near && !keep) {
                level_start_count = fb_level_count[level];
                for (i = 0; i < level_start_count; i++) level_start[i] = fb_level_rows[level][i];
            } else {
                level_start_count = keep || shortcut != 1 ? fb_save_ws(level_start) : 0;
                /* a far call: with this level's rows (the shortcut's: every row so far), each on the side
                 * nearer zero (the least-norm forces fall short of a target rather than overshoot it):
                 * at the end they are active (met, or soft and missed), and fewer iterations add them */
                if (FB_COLD_WRENCH_START && !near && !keep)
                    for (row = shortcut == 1 ? FB_NC_HARD : start; row < end; row++)
                        level_start[level_start_count++] = row | (ws_dupper[row] + ws_dlower[row] > 0 ? DAQP_LOWER << 16 : 0);
            }
            fb_work.m = end;
            /* a shortcut that guessed wrong tends to take long to find out: cut short, level by level */
            fb_settings.iter_limit = shortcut == 1 ? FB_SHORTCUT_ITERATIONS : FLEXBEE_ALLOC_MAX_ITERATIONS;
            first_rho = fb_level_rho(start, end);
            fb_settings.rho_soft = first_rho;
            soft = -1;
            passes_done = 0;
            /* met exactly if it can be: this level's rows hard (d_lower = d_upper = target); if that LDP
             * is infeasible, again from the same start with them soft. Soft first where the level is
             * expected not to be met: the last near call could not (fb_level_soft), the shortcut guesses
             * so, or the level above could not (after that, on the counters' box set, none could); if its
             * miss certifies that the level cannot be met (fb_cannot_be_met) the hard LDP is skipped,
             * else it is tried from the soft LDP's working set (the same answers, fewer iterations) */
            soft_first = shortcut == 1 ? (near ? fb_level_soft[level] : FB_COLD_GUESS && level == FB_LEVELS - 1)
                                       : (near && fb_level_soft[level]) || (level > 0 && soft_now[level - 1]);
            if (level == known_unmet && (level == 0 || !soft_now[level - 1])) {
                /* the shortcut's infeasible LDP (or the targets test) proved it, the levels above being met */
                fb_mark_ws(level_start, level_start_count, start, end, DAQP_SOFT);
                exitflag = fb_level_ldp_marked(start, DAQP_SOFT, &iterations);
                soft = 1;
            } else if (soft_first) { /* an infeasible soft LDP means an infeasible hard one */
                fb_mark_ws(level_start, level_start_count, start, end, DAQP_SOFT);
                exitflag = fb_level_ldp_marked(start, DAQP_SOFT, &iterations);
                soft = 1;
                rho_last = first_rho;
                if (FB_PASSES_FIRST && !fb_ws_full && (exitflag == DAQP_EXIT_OPTIMAL || exitflag == DAQP_EXIT_SOFT_OPTIMAL)
                    && !fb_cannot_be_met(start, end, first_rho) && !fb_farkas_cannot_be_met(start, end)) {
                    /* uncertified: the passes first (needed if it cannot be met), whose smaller rho makes
                     * the certificates stronger, then the hard attempt only if still uncertified */
                    exitflag = fb_near_miss_passes(start, end, first_rho, wrench, exitflag, &iterations, &rho_last,
                                                   FB_PASSES_REGULAR);
                    passes_done = 1; /* the fine ones only if the hard attempt fails (it may meet the level) */
                }
                if (!fb_ws_full && (exitflag == DAQP_EXIT_OPTIMAL || exitflag == DAQP_EXIT_SOFT_OPTIMAL)
                    && !fb_cannot_be_met(start, end, rho_last) && !fb_farkas_cannot_be_met(start, end)) {
                    int soft_rows[FB_WS_MAX];
                    c_float soft_u[FB_N];
                    const int count = fb_save_ws(soft_rows), soft_exitflag = exitflag;
                    for (i = 0; i < FB_N; i++) soft_u[i] = ws_u[i];
                    exitflag = fb_level_ldp_again(start, end, 0, &iterations); /* from soft_rows */
                    soft = exitflag == DAQP_EXIT_INFEASIBLE && !fb_ws_full;
                    if (soft) { /* it cannot: the soft answer and its working set back (not refactored:
                                 * the next LDP of this call activates its start afresh) */
                        fb_mark_ws(soft_rows, count, start, end, DAQP_SOFT);
                        for (i = 0; i < FB_N; i++) ws_u[i] = soft_u[i];
                        for (i = 0; i < fb_start_count; i++) ws_WS[i] = fb_start_rows[i];
                        fb_work.n_active = fb_start_count;
                        fb_ws_factored = 0;
                        exitflag = soft_exitflag;
                    }
                }
            } else {
                if (keep) {
                    exitflag = fb_level_continue(&iterations);
                } else {
                    fb_mark_ws(level_start, level_start_count, start, end, 0);
                    exitflag = fb_level_ldp_marked(start, 0, &iterations);
                }
                soft = exitflag == DAQP_EXIT_INFEASIBLE && !fb_ws_full;
                if (soft) {
                    fb_mark_ws(level_start, level_start_count, start, end, DAQP_SOFT);
                    exitflag = fb_level_ldp_marked(start, DAQP_SOFT, &iterations);
                }
            }
            if (soft) /* missed by little: the near-miss passes */
                exitflag = fb_near_miss_passes(start, end, first_rho, wrench, exitflag, &iterations, &rho_last,
                                               passes_done ? FB_PASSES_FINE : FB_PASSES_REGULAR | FB_PASSES_FINE);
            fb_settings.rho_soft = FB_SOFT_RHO;
            if (shortcut == 1 && (fb_ws_full || (exitflag != DAQP_EXIT_OPTIMAL && exitflag != DAQP_EXIT_SOFT_OPTIMAL)))
                break; /* the levels it held cannot be met together (or it did not finish): level by level */
            if (shortcut == 1) shortcut = 2;
            if (fb_ws_full || (exitflag != DAQP_EXIT_OPTIMAL && exitflag != DAQP_EXIT_SOFT_OPTIMAL)) {
                exitflag = DAQP_EXIT_ITERLIMIT; /* no answer of this level: the call falls back */
                break;
            }
            fb_level_soft[level] = soft_now[level] = soft;
            fb_level_count[level] = fb_save_ws(fb_level_rows[level]); /* for the next call */
            fb_hold_level(start, end, soft ? FB_SLAB : FB_MET_SLAB);
        }
        fb_settings.iter_limit = FLEXBEE_ALLOC_MAX_ITERATIONS;
        if (shortcut != 1) break;
        /* the shortcut failed: its levels' targets back, then the shortcut a level up or level by level
         * (known_unmet: if its infeasible LDP held levels that were all met, the last of them is the one
         * that cannot be; a shortcut that did not finish tells nothing) */
        if (!fb_ws_full && exitflag == DAQP_EXIT_INFEASIBLE) known_unmet = level - 1;
        guess = FB_SHORTCUT_LADDER && !near && first > 1 ? first - 1 : 0;
        fb_set_level_bounds(wrench);
        fb_ws_full = 0;
        exitflag = DAQP_EXIT_OPTIMAL;
    }
    return fb_levels_answer(exitflag, iterations, f);
}
#define FB_SOLVE fb_solve_levels
#endif /* FB_EXACT_LEVELS */
#endif /* FB_HIERARCHY */

static int fb_status_of(const flexbee_real w[6], const flexbee_real f[12]) {
    /* |w - A f| / max(|w|, 1) as result.relative_error: scaled by max |w_i| first, so that squares of a
     * huge demand (1e38 in float) do not overflow */
    flexbee_real achieved[6], error_sq = 0, demand_sq = 0, scale = 1, demand_norm;
    int i;
    flexbee_alloc_achieved(f, achieved);
    for (i = 0; i < 6; i++) {
        const flexbee_real magnitude = w[i] < 0 ? -w[i] : w[i];
        if (magnitude > scale) scale = magnitude;
    }
    for (i = 0; i < 6; i++) {
        const flexbee_real error = (w[i] - achieved[i]) / scale, demand = w[i] / scale;
        error_sq += error * error;
        demand_sq += demand * demand;
    }
    demand_norm = FB_SQRT(demand_sq);
    if (demand_norm < 1 / scale) demand_norm = 1 / scale;
    return FB_SQRT(error_sq) <= FB_ATTAINED_TOLERANCE * demand_norm ? FLEXBEE_ALLOC_OK : FLEXBEE_ALLOC_DEGRADED;
}

/* Input checks shared by both allocators: a negative code, or 0 with *usable_previous set. */
static int fb_check_inputs(const flexbee_real wrench[6], const flexbee_real *previous, const flexbee_real **usable) {
    *usable = NULL;
    if (previous != NULL && !fb_all_finite(previous, FB_N)) return FLEXBEE_ALLOC_INVALID_PREVIOUS;
    *usable = previous;
    if (!fb_all_finite(wrench, 6)) return FLEXBEE_ALLOC_INVALID_WRENCH;
    return 0;
}

int flexbee_alloc(const flexbee_real wrench[6], const flexbee_real previous[12], flexbee_real forces[12],
                  flexbee_real alpha[4], flexbee_real beta[4], flexbee_real omega[4], flexbee_real ropes[12]) {
    const flexbee_real *prev;
    flexbee_real requested[12];
    int status;
    fb_last_iterations = 0;
    if (FB_METHOD_PINV) /* generated with --method pinv: the paper's allocator behind the same contract */
        return flexbee_alloc_pinv(wrench, previous, forces, alpha, beta, omega, ropes);
    status = fb_check_inputs(wrench, previous, &prev);
    if (status < 0) {
        /* wrench non-finite: previous may still serve; previous non-finite: the straight command */
        fb_safe_forces(wrench[2], prev, requested);
    } else {
        flexbee_real capped[6];
        int j;
        /* as qp.py: far beyond anything attainable the demand is clipped before solving (q would
         * overflow the solver's accuracy); the status below still judges the demand as given */
        for (j = 0; j < 6; j++) capped[j] = fb_clip(wrench[j], -fb_demand_cap[j], fb_demand_cap[j]);
#if FB_RATE_LIMITS
        fb_set_rate_box(prev);
#endif
        fb_pseudo_inverse(capped, requested);
        if (!fb_inside_qp(requested)) {
            if (!FB_SOLVE(capped, requested, requested)) {
                fb_safe_forces(wrench[2], prev, requested);
                status = FLEXBEE_ALLOC_FALLBACK;
            } else if (fb_limit_violation(requested) > 0) {
                fb_clip_to_limits(requested);
            }
        }
    }
    /* within the polytope (or the safe command): the mixer's saturation is round-off at most and every
     * output is finite (the demand was capped) */
    fb_command(requested, prev, forces, alpha, beta, omega, ropes);
    if (status == 0) status = fb_status_of(wrench, forces);
    return status;
}

int flexbee_alloc_pinv(const flexbee_real wrench[6], const flexbee_real previous[12], flexbee_real forces[12],
                       flexbee_real alpha[4], flexbee_real beta[4], flexbee_real omega[4], flexbee_real ropes[12]) {
    const flexbee_real *prev;
    flexbee_real requested[12];
    int status = fb_check_inputs(wrench, previous, &prev);
    if (status == 0) {
        fb_pseudo_inverse(wrench, requested);
        /* the commands of A+ w; where they miss the demand (A+ w broke a limit and was saturated):
         * FLEXBEE_ALLOC_LIMIT, Python's degraded */
        if (fb_all_finite(requested, FB_N)) {
            fb_command(requested, prev, forces, alpha, beta, omega, ropes);
            /* as base.py: finite forces and thrusts (so omega) make every output finite */
            if (fb_all_finite(forces, FB_N) && fb_all_finite(omega, 4))
                return fb_status_of(wrench, forces) == FLEXBEE_ALLOC_OK ? FLEXBEE_ALLOC_OK : FLEXBEE_ALLOC_LIMIT;
        }
        /* a finite demand so large that A+ w or a norm overflows flexbee_real (mz = 1e308, or 1e38 in
         * float): unusable in this precision, so invalid with the safe command (base.py) */
        status = FLEXBEE_ALLOC_INVALID_WRENCH;
    }
    fb_safe_forces(wrench[2], prev, requested);
    fb_command(requested, prev, forces, alpha, beta, omega, ropes);
    return status;
}
