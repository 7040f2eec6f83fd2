"""The Gauss-Newton QP of the NMPC solved by HPIPM called directly from C, in one call per QP.

CasADi's ``conic("hpipm")`` converts its sparse matrices to HPIPM's stage blocks, creates HPIPM's
workspace (malloc) at every call and boxes every variable: the states, unbounded in our OCP, get
+-``inf`` bounds (1e3 here, because HPIPM did not converge with 1e8), 50 inequalities a stage that
the OCP does not have. Here the QP data functions (CasADi-generated C, in the same shared library)
and HPIPM are called from one C function: each stage's function writes its blocks where HPIPM
reads them (offsets computed once, below, in Python), only the variables with finite bounds
are boxed (x0 and the inputs, as acados does), and HPIPM's structures live as long as the solver.
The QP data are per-stage SX Functions (:meth:`NmpcOcp.stage_qp_functions`, acados' layout: small
function per kind of stage, called for each stage), which write their dense blocks straight into
HPIPM's buffers; the one MX Function over the whole horizon they replace needed an 800 KB work
vector and 5-7 times the compile time (docs/nmpc.md).
HPIPM and BLASFEO are the ones CasADi installs (``casadi/libhpipm.so``, its headers in
``casadi/include``): the library is linked against them, nothing is swapped.

Sign conventions (checked against CasADi's plugin on recorded QPs, tests/test_nmpc_hpipm.py): the
gap rows con = x_{k+1} - F(x_k, u_k) linearise to dx_{k+1} = F_x dx_k + F_u du_k + (lbg - con), so HPIPM's
A_k = F_x, B_k = F_u (the stage function's [dF/dx dF/du]), b_k = lbg - con; a multiplier in CasADi's sense (the Lagrangian f + lam' g)
is lam_ug - lam_lg for a path row and lam_ub - lam_lb for a bound, and -pi_k for a gap row.
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .ocp import NmpcOcp

#: HPIPM's modes, as its enum hpipm_mode numbers them
HPIPM_MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
#: the per-stage pieces of the column-major data buffer, in the order the C code reads their offsets
#: (A, B and C, D adjacent: a stage function writes [dF/dx dF/du] and [C D] in one column-major block each; the
#: gradient q, r is read from the QP's gradient vector itself)
DATA_PIECES = ("A", "B", "b", "Q", "S", "R", "C", "D", "lg", "ug", "lbx", "ubx", "lbu", "ubu")
#: the per-stage pieces of the solution buffer
SOLUTION_PIECES = ("u", "x", "pi", "lam_lbu", "lam_ubu", "lam_lbx", "lam_ubx", "lam_lg", "lam_ug")


def casadi_hpipm_flags() -> tuple[str, ...]:
    """Compiler and linker flags for HPIPM and BLASFEO as the installed CasADi ships them."""
    root = Path(ca.__file__).resolve().parent
    if not (root / "libhpipm.so").exists() or not (root / "include" / "hpipm_d_ocp_qp_ipm.h").exists():
        raise RuntimeError(f"this CasADi ({root}) ships no libhpipm.so with its headers: the direct HPIPM path "
                           f"cannot be built (use the conic path: GaussNewtonOptions(direct_hpipm=False))")
    return (f"-I{root / 'include'}", f"-L{root}", f"-Wl,-rpath,{root}", "-lhpipm", "-lblasfeo")


C_SOURCE = r"""
/* ---- flexbee_opt.control.hpipm_rti: the per-stage QP data above, solved by HPIPM, in one call ---- */
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_sol.h"
#include "hpipm_d_ocp_qp_red.h"

#define FB_NDATA 14
#define FB_NSOL 9
enum {FB_A, FB_B, FB_b, FB_Q, FB_S, FB_R, FB_C, FB_D, FB_lg, FB_ug, FB_lbx, FB_ubx, FB_lbu, FB_ubu};
enum {FB_u, FB_x, FB_pi, FB_lbu_l, FB_ubu_l, FB_lbx_l, FB_ubx_l, FB_lg_l, FB_ug_l};
/* stage k's functions (NmpcOcp.stage_qp_functions): dynamics (x_k, u_k, p_model) -> (F, [dF/dx dF/du]);
   cost (x_k, u_k, ref_k, u_prev, |lam| of its path rows) -> (Q, S, R, grad, cost); path (x_k, u_k, ref_k) ->
   (rows, [C D]); the terminal (x_N, ref_N) -> (Q, grad, cost) */
#define FB_STAGE_ARGS 5
#define FB_STAGE_RES 5

typedef struct {
  int N, n_w, n_g, prev_off;
  int *nx, *nu, *nbx, *nbu, *ng, *ns;
  const int *data_off, *sol_off;           /* FB_NDATA x (N+1), FB_NSOL x (N+1); -1: absent */
  const int *x_off, *ref_off, *row_off;    /* per stage: x_k in w, ref_k in p, its first constraint row */
  const int *con_lo, *con_hi, *box_lo, *box_hi, *w_src, *lam_g_src, *lam_x_src;
  double *data, *sol;
  const casadi_real **arg; casadi_real **res; casadi_int *iw; casadi_real *w;
  void *mem_dim, *mem_qp, *mem_sol, *mem_arg, *mem_ws;
  struct d_ocp_qp_dim dim; struct d_ocp_qp qp; struct d_ocp_qp_sol qp_sol;
  struct d_ocp_qp_ipm_arg ipm_arg; struct d_ocp_qp_ipm_ws ws;
  /* eliminate: x0 (lbx = ubx on stage 0) taken out of the QP by HPIPM's reduce_eq_dof, as acados does */
  int eliminate, fallback;
  void *mem_dim_red, *mem_qp_red, *mem_sol_red, *mem_red_arg, *mem_red_ws;
  struct d_ocp_qp_dim dim_red; struct d_ocp_qp qp_red; struct d_ocp_qp_sol sol_red;
  struct d_ocp_qp_reduce_eq_dof_arg red_arg; struct d_ocp_qp_reduce_eq_dof_ws red_ws;
  /* fallback: a second HPIPM mode that solves again a QP the first did not */
  void *mem_arg2, *mem_ws2;
  struct d_ocp_qp_ipm_arg ipm_arg2; struct d_ocp_qp_ipm_ws ws2;
} fb_rti;

static void *fb_alloc(size_t size) {
  void *p = NULL;
  if (posix_memalign(&p, 64, size ? size : 64)) return NULL;
  memset(p, 0, size ? size : 64);
  return p;
}

static double fb_pick(const double *s, int source) {
  return source > 0 ? s[source - 1] : (source < 0 ? -s[-source - 1] : 0.0);
}

static double fb_seconds(void) {
  struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec;
}

CASADI_SYMBOL_EXPORT void fb_rti_free(fb_rti *m) {
  if (!m) return;
  free(m->nx); free(m->data); free(m->sol);
  free(m->arg); free(m->res); free(m->iw); free(m->w);
  free(m->mem_dim); free(m->mem_qp); free(m->mem_sol); free(m->mem_arg); free(m->mem_ws);
  free(m->mem_dim_red); free(m->mem_qp_red); free(m->mem_sol_red); free(m->mem_red_arg); free(m->mem_red_ws);
  free(m->mem_arg2); free(m->mem_ws2);
  free(m);
}

static void fb_arg_defaults(struct d_ocp_qp_ipm_arg *arg, int mode, int iter_max, int warm_start, double tolerance) {
  d_ocp_qp_ipm_arg_set_default((enum hpipm_mode) mode, arg);
  d_ocp_qp_ipm_arg_set_iter_max(&iter_max, arg);
  d_ocp_qp_ipm_arg_set_warm_start(&warm_start, arg);
  if (tolerance > 0) {
    d_ocp_qp_ipm_arg_set_tol_stat(&tolerance, arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&tolerance, arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&tolerance, arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&tolerance, arg);
  }
}

/* dims: nx, nu, nbx, nbu, ng (N+1 each); idxbx, idxbu: the boxed indices, stage after stage;
   x_off, ref_off, row_off: N+1 each; prev_off: the last forces in p; eliminate: take x0 out (stage 0's
   boxes are all of x0, lbx = ubx); fallback_mode: a mode that solves again what mode did not (-1: none) */
CASADI_SYMBOL_EXPORT fb_rti *fb_rti_create(int N, int n_w, int n_g, int n_data, int n_sol, int prev_off,
    const int *dims, const int *idxbx, const int *idxbu, const int *data_off, const int *sol_off,
    const int *x_off, const int *ref_off, const int *row_off, const int *con_lo, const int *con_hi,
    const int *box_lo, const int *box_hi, const int *w_src, const int *lam_g_src, const int *lam_x_src,
    int mode, int iter_max, int warm_start, double tolerance, int eliminate, int fallback_mode) {
  casadi_int sz_arg = FB_STAGE_ARGS, sz_res = FB_STAGE_RES, sz_iw = 0, sz_w = 0, a, r, iw, w;
  int k, off, *idxbxe;
  struct d_ocp_qp_dim *solved;
  fb_rti *m = fb_alloc(sizeof(fb_rti));
  if (!m) return NULL;
  m->N = N; m->n_w = n_w; m->n_g = n_g; m->prev_off = prev_off;
  m->nx = malloc(6 * (N + 1) * sizeof(int));
  memcpy(m->nx, dims, 5 * (N + 1) * sizeof(int));
  m->nu = m->nx + (N + 1); m->nbx = m->nu + (N + 1); m->nbu = m->nbx + (N + 1); m->ng = m->nbu + (N + 1);
  m->ns = m->ng + (N + 1);
  for (k = 0; k <= N; ++k) m->ns[k] = 0;
  m->data_off = data_off; m->sol_off = sol_off; m->x_off = x_off; m->ref_off = ref_off; m->row_off = row_off;
  m->con_lo = con_lo; m->con_hi = con_hi; m->box_lo = box_lo; m->box_hi = box_hi; m->w_src = w_src;
  m->lam_g_src = lam_g_src; m->lam_x_src = lam_x_src;
  m->data = fb_alloc(n_data * sizeof(double));
  m->sol = fb_alloc(n_sol * sizeof(double));
  for (k = 0; k < FB_N_WORK; ++k) {  /* one work vector, the largest any stage function needs */
    FB_WORK[k](&a, &r, &iw, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (iw > sz_iw) sz_iw = iw;
    if (w > sz_w) sz_w = w;
  }
  m->arg = fb_alloc(sz_arg * sizeof(void *));
  m->res = fb_alloc(sz_res * sizeof(void *));
  m->iw = fb_alloc((sz_iw + 1) * sizeof(casadi_int));
  m->w = fb_alloc((sz_w + 1) * sizeof(casadi_real));

  m->mem_dim = fb_alloc(d_ocp_qp_dim_memsize(N));
  d_ocp_qp_dim_create(N, &m->dim, m->mem_dim);
  d_ocp_qp_dim_set_all(m->nx, m->nu, m->nbx, m->nbu, m->ng, m->ns, &m->dim);
  m->eliminate = eliminate && m->nbx[0] == m->nx[0];
  if (m->eliminate) d_ocp_qp_dim_set_nbxe(0, m->nbx[0], &m->dim);
  m->mem_qp = fb_alloc(d_ocp_qp_memsize(&m->dim));
  d_ocp_qp_create(&m->dim, &m->qp, m->mem_qp);
  m->mem_sol = fb_alloc(d_ocp_qp_sol_memsize(&m->dim));
  d_ocp_qp_sol_create(&m->dim, &m->qp_sol, m->mem_sol);
  solved = &m->dim;
  if (m->eliminate) {
    m->mem_dim_red = fb_alloc(d_ocp_qp_dim_memsize(N));
    d_ocp_qp_dim_create(N, &m->dim_red, m->mem_dim_red);
    d_ocp_qp_dim_reduce_eq_dof(&m->dim, &m->dim_red);
    m->mem_qp_red = fb_alloc(d_ocp_qp_memsize(&m->dim_red));
    d_ocp_qp_create(&m->dim_red, &m->qp_red, m->mem_qp_red);
    m->mem_sol_red = fb_alloc(d_ocp_qp_sol_memsize(&m->dim_red));
    d_ocp_qp_sol_create(&m->dim_red, &m->sol_red, m->mem_sol_red);
    m->mem_red_arg = fb_alloc(d_ocp_qp_reduce_eq_dof_arg_memsize());
    d_ocp_qp_reduce_eq_dof_arg_create(&m->red_arg, m->mem_red_arg);
    d_ocp_qp_reduce_eq_dof_arg_set_default(&m->red_arg);
    { int one = 1;  /* every part of the solution back, the unchanged stages not copied */
      d_ocp_qp_reduce_eq_dof_arg_set_alias_unchanged(&one, &m->red_arg);
      d_ocp_qp_reduce_eq_dof_arg_set_comp_prim_sol(&one, &m->red_arg);
      d_ocp_qp_reduce_eq_dof_arg_set_comp_dual_sol_eq(&one, &m->red_arg);
      d_ocp_qp_reduce_eq_dof_arg_set_comp_dual_sol_ineq(&one, &m->red_arg); }
    m->mem_red_ws = fb_alloc(d_ocp_qp_reduce_eq_dof_ws_memsize(&m->dim));
    d_ocp_qp_reduce_eq_dof_ws_create(&m->dim, &m->red_ws, m->mem_red_ws);
    solved = &m->dim_red;
  }
  m->mem_arg = fb_alloc(d_ocp_qp_ipm_arg_memsize(solved));
  d_ocp_qp_ipm_arg_create(solved, &m->ipm_arg, m->mem_arg);
  fb_arg_defaults(&m->ipm_arg, mode, iter_max, warm_start, tolerance);
  m->mem_ws = fb_alloc(d_ocp_qp_ipm_ws_memsize(solved, &m->ipm_arg));
  d_ocp_qp_ipm_ws_create(solved, &m->ipm_arg, &m->ws, m->mem_ws);
  m->fallback = fallback_mode >= 0;
  if (m->fallback) {
    m->mem_arg2 = fb_alloc(d_ocp_qp_ipm_arg_memsize(solved));
    d_ocp_qp_ipm_arg_create(solved, &m->ipm_arg2, m->mem_arg2);
    fb_arg_defaults(&m->ipm_arg2, fallback_mode, iter_max, warm_start, tolerance);
    m->mem_ws2 = fb_alloc(d_ocp_qp_ipm_ws_memsize(solved, &m->ipm_arg2));
    d_ocp_qp_ipm_ws_create(solved, &m->ipm_arg2, &m->ws2, m->mem_ws2);
  }
  if (!m->data || !m->sol || !m->arg || !m->res || !m->iw || !m->w || !m->mem_ws || (m->fallback && !m->mem_ws2)
      || (m->eliminate && !m->mem_red_ws)) { fb_rti_free(m); return NULL; }
  if (m->eliminate) {
    idxbxe = malloc(m->nbx[0] * sizeof(int));
    for (k = 0; k < m->nbx[0]; ++k) idxbxe[k] = k;
    d_ocp_qp_set_idxbxe(0, idxbxe, &m->qp);
    free(idxbxe);
  }
  for (k = 0, off = 0; k <= N; ++k) {  /* the boxed indices do not change: set once */
    if (m->nbx[k]) d_ocp_qp_set_idxbx(k, (int *) idxbx + off, &m->qp);
    off += m->nbx[k];
  }
  for (k = 0, off = 0; k <= N; ++k) {
    if (m->nbu[k]) d_ocp_qp_set_idxbu(k, (int *) idxbu + off, &m->qp);
    off += m->nbu[k];
  }
  return m;
}

/* one HPIPM option by its name into arg; the fields its setter by name does not know (it would exit) are
   written into the structure */
static void fb_arg_set(struct d_ocp_qp_ipm_arg *arg, const char *field, double value, int is_int) {
  int integer = (int) value;
  if (!strcmp(field, "abs_form")) arg->abs_form = integer;
  else if (!strcmp(field, "lq_fact")) arg->lq_fact = integer;
  else if (!strcmp(field, "itref_pred_max")) arg->itref_pred_max = integer;
  else if (!strcmp(field, "itref_corr_max")) arg->itref_corr_max = integer;
  else if (!strcmp(field, "stat_max")) arg->stat_max = integer;
  else if (is_int) d_ocp_qp_ipm_arg_set((char *) field, &integer, arg);
  else d_ocp_qp_ipm_arg_set((char *) field, &value, arg);
}

static int fb_ws_rebuild(struct d_ocp_qp_dim *dim, struct d_ocp_qp_ipm_arg *arg, struct d_ocp_qp_ipm_ws *ws,
                         void **mem) {
  free(*mem);
  *mem = fb_alloc(d_ocp_qp_ipm_ws_memsize(dim, arg));
  if (!*mem) return 1;
  d_ocp_qp_ipm_ws_create(dim, arg, ws, *mem);
  return 0;
}

/* one HPIPM option (of the main mode and, with which 0, of the fallback's too), its workspace built again */
CASADI_SYMBOL_EXPORT int fb_rti_set_option(fb_rti *m, const char *field, double value, int is_int, int main_only) {
  struct d_ocp_qp_dim *solved = m->eliminate ? &m->dim_red : &m->dim;
  fb_arg_set(&m->ipm_arg, field, value, is_int);
  if (fb_ws_rebuild(solved, &m->ipm_arg, &m->ws, &m->mem_ws)) return 1;
  if (m->fallback && !main_only) {
    fb_arg_set(&m->ipm_arg2, field, value, is_int);
    if (fb_ws_rebuild(solved, &m->ipm_arg2, &m->ws2, &m->mem_ws2)) return 1;
  }
  return 0;
}

#define FB_OFF(piece, k) m->data_off[(piece) * (m->N + 1) + (k)]
#define FB_SOFF(piece, k) m->sol_off[(piece) * (m->N + 1) + (k)]

/* The QP at (w, p, abs_lam) into HPIPM's blocks (m->data), its gradient, constraint values and cost:
   each stage's function writes its blocks where HPIPM reads them. Returns a stage function's error code. */
static int fb_rti_fill(fb_rti *m, const double *w, const double *p, const double *abs_lam, const double *lbx,
    const double *ubx, const double *lbg, const double *ubg, double *grad, double *con, double *f) {
  int i, k, flag;
  double *d = m->data, cost;
  const int N = m->N;
  *f = 0.0;
  for (k = 0; k <= N; ++k) {
    const int x = m->x_off[k], rows = m->row_off[k];
    if (k == N) {
      m->arg[0] = w + x; m->arg[1] = p + m->ref_off[k];
      m->res[0] = d + FB_OFF(FB_Q, k); m->res[1] = grad + x; m->res[2] = &cost;
      if ((flag = FB_COST[k](m->arg, m->res, m->iw, m->w, 0))) return flag;
      *f += cost;
      continue;
    }
    m->arg[0] = w + x; m->arg[1] = w + x + m->nx[k]; m->arg[2] = p;
    m->res[0] = con + rows; m->res[1] = d + FB_OFF(FB_A, k);  /* F, then [A B] */
    if ((flag = FB_DYNAMICS[k](m->arg, m->res, m->iw, m->w, 0))) return flag;
    for (i = 0; i < m->nx[k + 1]; ++i) con[rows + i] = w[m->x_off[k + 1] + i] - con[rows + i];  /* x_{k+1} - F */
    m->arg[2] = p + m->ref_off[k]; m->arg[3] = p + m->prev_off; m->arg[4] = abs_lam + rows + m->nx[k + 1];
    m->res[0] = d + FB_OFF(FB_Q, k); m->res[1] = d + FB_OFF(FB_S, k); m->res[2] = d + FB_OFF(FB_R, k);
    m->res[3] = grad + x; m->res[4] = &cost;
    if ((flag = FB_COST[k](m->arg, m->res, m->iw, m->w, 0))) return flag;
    *f += cost;
    m->res[0] = con + rows + m->nx[k + 1]; m->res[1] = d + FB_OFF(FB_C, k);  /* the path rows, then [C D] */
    if ((flag = FB_PATH[k](m->arg, m->res, m->iw, m->w, 0))) return flag;
  }
  for (i = 0; i < m->n_g; ++i) {
    d[m->con_lo[i]] = lbg[i] - con[i];
    if (m->con_hi[i] >= 0) d[m->con_hi[i]] = ubg[i] - con[i];
  }
  for (i = 0; i < m->n_w; ++i) if (m->box_lo[i] >= 0) {
    d[m->box_lo[i]] = lbx[i] - w[i];
    d[m->box_hi[i]] = ubx[i] - w[i];
  }
  return 0;
}

/* The QP's data alone (what HPIPM would be given), copied into data_out (n_data): for tests. */
CASADI_SYMBOL_EXPORT int fb_rti_qp_data(fb_rti *m, const double *w, const double *p, const double *abs_lam,
    const double *lbx, const double *ubx, const double *lbg, const double *ubg, double *grad, double *con,
    double *f, double *data_out, int n_data) {
  int flag = fb_rti_fill(m, w, p, abs_lam, lbx, ubx, lbg, ubg, grad, con, f);
  if (!flag) memcpy(data_out, m->data, n_data * sizeof(double));
  return flag;
}

/* One QP: its data at (w, p, abs_lam), the step, multipliers (CasADi's signs), gradient, constraint
   values and cost. info: status, iterations, seconds of the data, seconds of HPIPM, and HPIPM's
   residuals (stationarity, equality, inequality, complementarity). Returns the data's error code. */
CASADI_SYMBOL_EXPORT int fb_rti_solve(fb_rti *m, const double *w, const double *p, const double *abs_lam,
    const double *lbx, const double *ubx, const double *lbg, const double *ubg, double *grad, double *con,
    double *f, double *step, double *lam_g, double *lam_x, double *info) {
  int i, k, flag, status, iter, iter2 = 0, fallback = 0;
  double *d = m->data, *s = m->sol, t0, t1, t2;
  struct d_ocp_qp *qp = m->eliminate ? &m->qp_red : &m->qp;
  struct d_ocp_qp_sol *qp_sol = m->eliminate ? &m->sol_red : &m->qp_sol;
  struct d_ocp_qp_ipm_ws *ws = &m->ws;
  const int N = m->N;
  t0 = fb_seconds();
  flag = fb_rti_fill(m, w, p, abs_lam, lbx, ubx, lbg, ubg, grad, con, f);
  if (flag) return flag;
  for (k = 0; k <= N; ++k) {
    if (k < N) {
      d_ocp_qp_set_A(k, d + FB_OFF(FB_A, k), &m->qp);
      d_ocp_qp_set_B(k, d + FB_OFF(FB_B, k), &m->qp);
      d_ocp_qp_set_b(k, d + FB_OFF(FB_b, k), &m->qp);
    }
    d_ocp_qp_set_Q(k, d + FB_OFF(FB_Q, k), &m->qp);
    d_ocp_qp_set_q(k, grad + m->x_off[k], &m->qp);
    if (m->nu[k]) {
      d_ocp_qp_set_S(k, d + FB_OFF(FB_S, k), &m->qp);
      d_ocp_qp_set_R(k, d + FB_OFF(FB_R, k), &m->qp);
      d_ocp_qp_set_r(k, grad + m->x_off[k] + m->nx[k], &m->qp);
    }
    if (m->ng[k]) {
      d_ocp_qp_set_C(k, d + FB_OFF(FB_C, k), &m->qp);
      if (m->nu[k]) d_ocp_qp_set_D(k, d + FB_OFF(FB_D, k), &m->qp);
      d_ocp_qp_set_lg(k, d + FB_OFF(FB_lg, k), &m->qp);
      d_ocp_qp_set_ug(k, d + FB_OFF(FB_ug, k), &m->qp);
    }
    if (m->nbx[k]) {
      d_ocp_qp_set_lbx(k, d + FB_OFF(FB_lbx, k), &m->qp);
      d_ocp_qp_set_ubx(k, d + FB_OFF(FB_ubx, k), &m->qp);
    }
    if (m->nbu[k]) {
      d_ocp_qp_set_lbu(k, d + FB_OFF(FB_lbu, k), &m->qp);
      d_ocp_qp_set_ubu(k, d + FB_OFF(FB_ubu, k), &m->qp);
    }
  }
  if (m->eliminate) d_ocp_qp_reduce_eq_dof(&m->qp, &m->qp_red, &m->red_arg, &m->red_ws);
  t1 = fb_seconds();
  d_ocp_qp_ipm_solve(qp, qp_sol, &m->ipm_arg, ws);
  d_ocp_qp_ipm_get_status(ws, &status);
  d_ocp_qp_ipm_get_iter(ws, &iter);
  if (status != 0 && m->fallback) {
    fallback = 1; iter2 = iter; ws = &m->ws2;
    d_ocp_qp_ipm_solve(qp, qp_sol, &m->ipm_arg2, ws);
    d_ocp_qp_ipm_get_status(ws, &status);
    d_ocp_qp_ipm_get_iter(ws, &iter);
    iter += iter2;
  }
  t2 = fb_seconds();
  if (m->eliminate) d_ocp_qp_restore_eq_dof(&m->qp, &m->sol_red, &m->qp_sol, &m->red_arg, &m->red_ws);
  for (k = 0; k <= N; ++k) {
    if (m->nu[k]) d_ocp_qp_sol_get_u(k, &m->qp_sol, s + FB_SOFF(FB_u, k));
    d_ocp_qp_sol_get_x(k, &m->qp_sol, s + FB_SOFF(FB_x, k));
    if (k < N) d_ocp_qp_sol_get_pi(k, &m->qp_sol, s + FB_SOFF(FB_pi, k));
    if (m->nbu[k]) {
      d_ocp_qp_sol_get_lam_lbu(k, &m->qp_sol, s + FB_SOFF(FB_lbu_l, k));
      d_ocp_qp_sol_get_lam_ubu(k, &m->qp_sol, s + FB_SOFF(FB_ubu_l, k));
    }
    if (m->nbx[k]) {
      d_ocp_qp_sol_get_lam_lbx(k, &m->qp_sol, s + FB_SOFF(FB_lbx_l, k));
      d_ocp_qp_sol_get_lam_ubx(k, &m->qp_sol, s + FB_SOFF(FB_ubx_l, k));
    }
    if (m->ng[k]) {
      d_ocp_qp_sol_get_lam_lg(k, &m->qp_sol, s + FB_SOFF(FB_lg_l, k));
      d_ocp_qp_sol_get_lam_ug(k, &m->qp_sol, s + FB_SOFF(FB_ug_l, k));
    }
  }
  for (i = 0; i < m->n_w; ++i) step[i] = s[m->w_src[i]];
  /* a multiplier: two signed sources, index + 1 with its sign (0: none) */
  for (i = 0; i < m->n_g; ++i) lam_g[i] = fb_pick(s, m->lam_g_src[2 * i]) + fb_pick(s, m->lam_g_src[2 * i + 1]);
  for (i = 0; i < m->n_w; ++i) lam_x[i] = fb_pick(s, m->lam_x_src[2 * i]) + fb_pick(s, m->lam_x_src[2 * i + 1]);
  info[0] = status; info[1] = iter; info[2] = t1 - t0; info[3] = t2 - t1;
  d_ocp_qp_ipm_get_max_res_stat(ws, info + 4);
  d_ocp_qp_ipm_get_max_res_eq(ws, info + 5);
  d_ocp_qp_ipm_get_max_res_ineq(ws, info + 6);
  d_ocp_qp_ipm_get_max_res_comp(ws, info + 7);
  info[8] = fallback;
  return 0;
}
"""


def c_source(ocp: NmpcOcp) -> str:
    """The C above with its tables of stage k's QP data functions (:meth:`NmpcOcp.stage_qp_names`), k = 0 .. N
    (the terminal's is its cost; its dynamics and path entries are unused)."""
    parts = [ocp.stage_qp_names(k) for k in range(ocp.N + 1)]
    terminal = parts[-1][0]
    dynamics = [names[0] for names in parts[:-1]] + [terminal]
    cost = [names[1] for names in parts[:-1]] + [terminal]
    path = [names[2] for names in parts[:-1]] + [terminal]
    unique = list(dict.fromkeys(name for names in parts for name in names))
    n = len(parts)
    lines = ["typedef int (*fb_stage_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);",
             "typedef int (*fb_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);",
             f"static const fb_stage_fn FB_DYNAMICS[{n}] = {{{', '.join(dynamics)}}};",
             f"static const fb_stage_fn FB_COST[{n}] = {{{', '.join(cost)}}};",
             f"static const fb_stage_fn FB_PATH[{n}] = {{{', '.join(path)}}};",
             f"#define FB_N_WORK {len(unique)}",
             f"static const fb_work_fn FB_WORK[{len(unique)}] = {{{', '.join(name + '_work' for name in unique)}}};"]
    return "\n" + "\n".join(lines) + "\n" + C_SOURCE


INFO_SIZE = 9
#: HPIPM options settable by name (d_ocp_qp_ipm_arg_set; abs_form, lq_fact, itref_*, stat_max, which that setter does
#: not know, are written into the structure), integer ones; the others are real
INTEGER_OPTIONS = ("iter_max", "stat_max", "pred_corr", "cond_pred_corr", "ric_alg", "comp_dual_sol_eq",
                   "comp_res_exit", "comp_res_pred", "split_step", "var_init_scheme", "t_lam_min", "t0_init",
                   "update_fact_exit", "warm_start", "abs_form", "lq_fact", "itref_pred_max", "itref_corr_max")
REAL_OPTIONS = ("mu0", "alpha_min", "tol_stat", "tol_eq", "tol_ineq", "tol_comp", "tol_dual_gap", "reg_prim",
                "lam_min", "t_min", "tau_min", "lam0_min", "t0_min")
#: HPIPM's return status (enum hpipm_status)
STATUS_NAMES = {0: "SUCCESS", 1: "MAX_ITER", 2: "MIN_STEP", 3: "NAN_SOL", 4: "INCONS_EQ"}


def status_name(status: int) -> str:
    return STATUS_NAMES.get(status, f"status {status}")


class _Offsets:
    """Sequential allocation of named per-stage pieces in one flat buffer."""

    def __init__(self, pieces: tuple[str, ...], stages: int):
        self.pieces, self.size = pieces, 0
        self.table = np.full((len(pieces), stages), -1, dtype=np.int32)

    def take(self, piece: str, k: int, size: int) -> int:
        if size <= 0:
            return -1
        start = self.size
        self.table[self.pieces.index(piece), k] = start
        self.size += size
        return start


@dataclass
class QpLayout:
    """Where HPIPM's stage blocks live in the data buffer, and index maps from CasADi's stage-ordered vectors
    (over w and g) to them."""

    dims: np.ndarray  #: nx, nu, nbx, nbu, ng (5 x (N + 1))
    idxbx: np.ndarray
    idxbu: np.ndarray
    data_off: np.ndarray
    sol_off: np.ndarray
    n_data: int
    n_sol: int
    x_off: np.ndarray  #: x_k's start in w (u_k follows it)
    ref_off: np.ndarray  #: stage k's reference block in p
    row_off: np.ndarray  #: stage k's first constraint row (its gap rows, then its path rows)
    prev_off: int  #: the last commanded forces in p
    con_lo: np.ndarray
    con_hi: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    w_src: np.ndarray
    lam_g_src: np.ndarray
    lam_x_src: np.ndarray
    unboxed: np.ndarray  #: variables without a box: their bounds must stay infinite

    def block(self, data: np.ndarray, piece: str, k: int) -> np.ndarray:
        """Piece ``piece`` (DATA_PIECES) of stage k in a data buffer, as HPIPM reads it (matrices column-major)."""
        nx, nu, nbx, nbu, ng = (int(v) for v in self.dims[:, k])
        nxn = int(self.dims[0, k + 1]) if k + 1 < self.dims.shape[1] else 0
        shape = {"A": (nxn, nx), "B": (nxn, nu), "b": (nxn,), "Q": (nx, nx), "S": (nu, nx), "R": (nu, nu),
                 "C": (ng, nx), "D": (ng, nu), "lg": (ng,), "ug": (ng,), "lbx": (nbx,), "ubx": (nbx,),
                 "lbu": (nbu,), "ubu": (nbu,)}[piece]
        start = int(self.data_off[DATA_PIECES.index(piece), k])
        if start < 0:
            return np.zeros(shape)
        return data[start:start + int(np.prod(shape))].reshape(shape, order="F")


def qp_layout(ocp: NmpcOcp, lbx: np.ndarray, ubx: np.ndarray) -> QpLayout:
    """The maps for ``ocp``'s QP; the boxed variables are those with a finite bound in ``lbx``/``ubx``."""
    N, s = ocp.N, ocp.structure
    nx, nu, ng = list(s.nx), list(s.nu), list(s.ng)
    # every variable: (stage, is_input, local index)
    stage_of, is_input, local = np.zeros(ocp.n_w, int), np.zeros(ocp.n_w, bool), np.zeros(ocp.n_w, int)
    for k in range(N + 1):
        xs = ocp.state_index(k)
        stage_of[xs], local[xs] = k, np.arange(nx[k])
        if k < N:
            us = ocp.input_index(k)
            stage_of[us], is_input[us], local[us] = k, True, np.arange(nu[k])
    boxed = np.isfinite(lbx) | np.isfinite(ubx)
    box_pos = np.full(ocp.n_w, -1)
    idxbx, idxbu, nbx, nbu = [], [], [], []
    for k in range(N + 1):
        for inputs, idx, counts in ((False, idxbx, nbx), (True, idxbu, nbu)):
            members = np.flatnonzero(boxed & (stage_of == k) & (is_input == inputs))
            box_pos[members] = np.arange(members.size)
            idx += list(local[members])
            counts.append(members.size)
    data = _Offsets(DATA_PIECES, N + 1)
    sol = _Offsets(SOLUTION_PIECES, N + 1)
    for k in range(N + 1):
        nxk, nuk, nxn = nx[k], nu[k], (nx[k + 1] if k < N else 0)
        # A, B and C, D in this order: a stage function writes each pair as one column-major block
        for piece, size in (("A", nxn * nxk), ("B", nxn * nuk), ("b", nxn), ("Q", nxk * nxk), ("S", nuk * nxk),
                            ("R", nuk * nuk), ("C", ng[k] * nxk), ("D", ng[k] * nuk), ("lg", ng[k]), ("ug", ng[k]),
                            ("lbx", nbx[k]), ("ubx", nbx[k]), ("lbu", nbu[k]), ("ubu", nbu[k])):
            data.take(piece, k, size)
        for piece, size in (("u", nuk), ("x", nxk), ("pi", nxn), ("lam_lbu", nbu[k]), ("lam_ubu", nbu[k]),
                            ("lam_lbx", nbx[k]), ("lam_ubx", nbx[k]), ("lam_lg", ng[k]), ("lam_ug", ng[k])):
            sol.take(piece, k, size)
    D, S = data.table, sol.table

    def at(table, pieces, piece, k):
        return table[pieces.index(piece), k]

    for k in range(N):
        if at(D, DATA_PIECES, "B", k) != at(D, DATA_PIECES, "A", k) + nx[k + 1] * nx[k] or (
                at(D, DATA_PIECES, "D", k) != at(D, DATA_PIECES, "C", k) + ng[k] * nx[k]):
            raise ValueError(f"stage {k}: the blocks [A B] and [C D] must be adjacent in the data buffer")
    # constraint rows: stage k's gap rows (nx[k+1]), then its path rows (ng[k])
    row_stage, row_gap, row_local = np.zeros(ocp.n_g, int), np.zeros(ocp.n_g, bool), np.zeros(ocp.n_g, int)
    row_off, start = [], 0
    for k in range(N):
        row_off.append(start)
        row_stage[start:start + nx[k + 1]], row_gap[start:start + nx[k + 1]] = k, True
        row_local[start:start + nx[k + 1]] = np.arange(nx[k + 1])
        start += nx[k + 1]
        row_stage[start:start + ng[k]], row_local[start:start + ng[k]] = k, np.arange(ng[k])
        start += ng[k]
    row_off.append(start)
    if start != ocp.n_g:
        raise ValueError(f"the OCP has {ocp.n_g} constraint rows, its structure {start}")
    con_lo = np.array([at(D, DATA_PIECES, "b" if row_gap[r] else "lg", row_stage[r]) + row_local[r]
                       for r in range(ocp.n_g)], dtype=np.int32)
    con_hi = np.array([-1 if row_gap[r] else at(D, DATA_PIECES, "ug", row_stage[r]) + row_local[r]
                       for r in range(ocp.n_g)], dtype=np.int32)
    box_lo, box_hi = np.full(ocp.n_w, -1, dtype=np.int32), np.full(ocp.n_w, -1, dtype=np.int32)
    lam_x_src = np.zeros((ocp.n_w, 2), dtype=np.int32)
    for i in np.flatnonzero(boxed):
        kind = "u" if is_input[i] else "x"
        box_lo[i] = at(D, DATA_PIECES, f"lb{kind}", stage_of[i]) + box_pos[i]
        box_hi[i] = at(D, DATA_PIECES, f"ub{kind}", stage_of[i]) + box_pos[i]
        lam_x_src[i] = [at(S, SOLUTION_PIECES, f"lam_ub{kind}", stage_of[i]) + box_pos[i] + 1,
                        -(at(S, SOLUTION_PIECES, f"lam_lb{kind}", stage_of[i]) + box_pos[i] + 1)]
    w_src = np.array([at(S, SOLUTION_PIECES, "u" if is_input[i] else "x", stage_of[i]) + local[i]
                      for i in range(ocp.n_w)], dtype=np.int32)
    lam_g_src = np.zeros((ocp.n_g, 2), dtype=np.int32)
    for r in range(ocp.n_g):
        k, lr = row_stage[r], row_local[r]
        if row_gap[r]:
            lam_g_src[r, 0] = -(at(S, SOLUTION_PIECES, "pi", k) + lr + 1)
        else:
            lam_g_src[r] = [at(S, SOLUTION_PIECES, "lam_ug", k) + lr + 1,
                            -(at(S, SOLUTION_PIECES, "lam_lg", k) + lr + 1)]
    dims = np.array([nx, nu, nbx, nbu, ng], dtype=np.int32)
    lay = ocp.layout
    return QpLayout(dims=dims, idxbx=np.array(idxbx, dtype=np.int32), idxbu=np.array(idxbu, dtype=np.int32),
                    data_off=np.ascontiguousarray(D), sol_off=np.ascontiguousarray(S), n_data=data.size,
                    n_sol=sol.size, x_off=np.array([ocp.state_index(k).start for k in range(N + 1)], dtype=np.int32),
                    ref_off=np.array([lay.stage_block(k).start for k in range(N + 1)], dtype=np.int32),
                    row_off=np.array(row_off, dtype=np.int32), prev_off=int(lay.previous_force.start),
                    con_lo=con_lo, con_hi=con_hi, box_lo=box_lo, box_hi=box_hi, w_src=w_src,
                    lam_g_src=np.ascontiguousarray(lam_g_src.ravel()),
                    lam_x_src=np.ascontiguousarray(lam_x_src.ravel()), unboxed=np.flatnonzero(~boxed))


@dataclass(frozen=True)
class QpSolution:
    step: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    grad: np.ndarray
    con: np.ndarray
    f: float
    status: int  #: HPIPM's: 0 success, 1 iteration limit, 2 minimum step, 3 NaN
    iterations: int
    data_seconds: float  #: the QP data, written into HPIPM's blocks (and x0 taken out, when it is)
    hpipm_seconds: float  #: HPIPM's solve alone (both modes', when the fallback mode solved it again)
    residuals: np.ndarray  #: HPIPM's stationarity, equality, inequality, complementarity
    fallback: bool = False  #: the first mode failed and the fallback mode solved it again


def _pointer(array: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(array.ctypes.data)


class DirectHpipm:
    """The per-stage QP data functions and HPIPM of one compiled library (:func:`c_source`), called once per QP
    through ctypes."""

    def __init__(self, library: Path, ocp: NmpcOcp, lbx: np.ndarray, ubx: np.ndarray, *, mode: str, iter_max: int,
                 tolerance: float | None, warm_start: int = 0, eliminate_x0: bool = False,
                 fallback_mode: str | None = None):
        if mode not in HPIPM_MODES:
            raise ValueError(f"hpipm_mode must be one of {sorted(HPIPM_MODES)}, got {mode!r}")
        if fallback_mode is not None and fallback_mode not in HPIPM_MODES:
            raise ValueError(f"hpipm_fallback_mode must be None or one of {sorted(HPIPM_MODES)}, got {fallback_mode!r}")
        self.layout = layout = qp_layout(ocp, lbx, ubx)
        self.n_w, self.n_g = ocp.n_w, ocp.n_g
        self._lib = ctypes.CDLL(str(library))
        create, solve, self._free = self._lib.fb_rti_create, self._lib.fb_rti_solve, self._lib.fb_rti_free
        create.restype, create.argtypes = ctypes.c_void_p, [ctypes.c_int] * 6 + [ctypes.c_void_p] * 15 + [
            ctypes.c_int] * 3 + [ctypes.c_double] + [ctypes.c_int] * 2
        solve.restype, solve.argtypes = ctypes.c_int, [ctypes.c_void_p] * 15
        self._free.restype, self._free.argtypes = None, [ctypes.c_void_p]
        self._data = self._lib.fb_rti_qp_data
        self._data.restype, self._data.argtypes = ctypes.c_int, [ctypes.c_void_p] * 12 + [ctypes.c_int]
        arrays = [layout.dims, layout.idxbx, layout.idxbu, layout.data_off, layout.sol_off, layout.x_off,
                  layout.ref_off, layout.row_off, layout.con_lo, layout.con_hi, layout.box_lo, layout.box_hi,
                  layout.w_src, layout.lam_g_src, layout.lam_x_src]
        self._keep = [np.ascontiguousarray(a, dtype=np.int32) for a in arrays]
        self._handle = create(ocp.N, ocp.n_w, ocp.n_g, layout.n_data, layout.n_sol, layout.prev_off,
                              *[_pointer(a) for a in self._keep], HPIPM_MODES[mode], int(iter_max), int(warm_start),
                              float(tolerance) if tolerance is not None else -1.0, int(bool(eliminate_x0)),
                              -1 if fallback_mode is None else HPIPM_MODES[fallback_mode])
        if not self._handle:
            raise RuntimeError("HPIPM's workspace could not be allocated")
        self._handle = ctypes.c_void_p(self._handle)
        self._solve = solve
        self._set = self._lib.fb_rti_set_option
        self._set.restype, self._set.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_double,
                                                               ctypes.c_int, ctypes.c_int]

    def set_option(self, name: str, value: float, *, main_only: bool = False) -> None:
        """One of HPIPM's options by its name (INTEGER_OPTIONS, REAL_OPTIONS), for both modes unless ``main_only``."""
        if name not in INTEGER_OPTIONS + REAL_OPTIONS:
            raise ValueError(f"unknown HPIPM option {name!r}; known: {sorted(INTEGER_OPTIONS + REAL_OPTIONS)}")
        if self._set(self._handle, name.encode(), float(value), int(name in INTEGER_OPTIONS), int(main_only)):
            raise RuntimeError("HPIPM's workspace could not be allocated")

    def __del__(self):
        handle = getattr(self, "_handle", None)
        if handle:
            self._free(handle)
            self._handle = None

    def _inputs(self, w, p, abs_lam, lbx, ubx, lbg, ubg) -> list[np.ndarray]:
        inputs = [np.ascontiguousarray(a, dtype=np.float64) for a in (w, p, abs_lam, lbx, ubx, lbg, ubg)]
        if np.any(np.isfinite(inputs[3][self.layout.unboxed])) or np.any(np.isfinite(inputs[4][self.layout.unboxed])):
            raise ValueError("a variable the QP was built without a bound on got a finite bound: rebuild the solver "
                             "with bounds of that pattern")
        return inputs

    def qp_data(self, w: np.ndarray, p: np.ndarray, abs_lam: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
                lbg: np.ndarray, ubg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """What HPIPM would be given for this QP: the data buffer (read it with ``layout.block``), the gradient
        (q, r), the constraint values and the cost; nothing is solved."""
        inputs = self._inputs(w, p, abs_lam, lbx, ubx, lbg, ubg)
        grad, con, f, data = np.empty(self.n_w), np.empty(self.n_g), np.empty(1), np.empty(self.layout.n_data)
        flag = self._data(self._handle, *[_pointer(a) for a in inputs], *[_pointer(a) for a in (grad, con, f, data)],
                          self.layout.n_data)
        if flag:
            raise RuntimeError(f"a QP data function failed (code {flag})")
        return data, grad, con, float(f[0])

    def solve(self, w: np.ndarray, p: np.ndarray, abs_lam: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
              lbg: np.ndarray, ubg: np.ndarray) -> QpSolution:
        inputs = self._inputs(w, p, abs_lam, lbx, ubx, lbg, ubg)
        grad, con, f = np.empty(self.n_w), np.empty(self.n_g), np.empty(1)
        step, lam_g, lam_x, info = np.empty(self.n_w), np.empty(self.n_g), np.empty(self.n_w), np.empty(INFO_SIZE)
        flag = self._solve(self._handle, *[_pointer(a) for a in inputs],
                           *[_pointer(a) for a in (grad, con, f, step, lam_g, lam_x, info)])
        if flag:
            raise RuntimeError(f"a QP data function failed (code {flag})")
        return QpSolution(step=step, lam_g=lam_g, lam_x=lam_x, grad=grad, con=con, f=float(f[0]), status=int(info[0]),
                          iterations=int(info[1]), data_seconds=float(info[2]), hpipm_seconds=float(info[3]),
                          residuals=info[4:8].copy(), fallback=bool(info[8]))


def library_flags() -> tuple[str, ...]:
    """The flags the direct path is built with (part of its cache key)."""
    return casadi_hpipm_flags()


def environment_ok() -> bool:
    """True when this CasADi ships HPIPM's library and headers."""
    try:
        casadi_hpipm_flags()
    except RuntimeError:
        return False
    return os.name == "posix"
