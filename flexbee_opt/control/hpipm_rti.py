"""The Gauss-Newton QP of the NMPC solved by HPIPM called directly from C, in one call per QP.

CasADi's ``conic("hpipm")`` converts its sparse matrices to HPIPM's stage blocks, creates HPIPM's
workspace (malloc) at every call and boxes every variable: the states, unbounded in our OCP, get
+-``inf`` bounds (1e3 here, because HPIPM did not converge with 1e8), 50 inequalities a stage that
the OCP does not have. Here the QP data Function (CasADi-generated C, in the same shared library)
and HPIPM are called from one C function: the data are scattered into HPIPM's column-major stage
blocks through index maps computed once (below, in Python), only the variables with finite bounds
are boxed (x0 and the inputs, as acados does), and HPIPM's structures live as long as the solver.
HPIPM and BLASFEO are the ones CasADi installs (``casadi/libhpipm.so``, its headers in
``casadi/include``): the library is linked against them, nothing is swapped.

Sign conventions (checked against CasADi's plugin on recorded QPs, tests/test_nmpc_hpipm.py): the
gap rows x_{k+1} - F(x_k, u_k) linearise to dx_{k+1} = -F_x dx_k - F_u du_k + (lbg - con), so HPIPM's
A_k = -F_x, B_k = -F_u, b_k = lbg - con; a multiplier in CasADi's sense (the Lagrangian f + lam' g)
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
DATA_PIECES = ("A", "B", "b", "Q", "S", "R", "q", "r", "C", "D", "lg", "ug", "lbx", "ubx", "lbu", "ubu")
#: the per-stage pieces of the solution buffer
SOLUTION_PIECES = ("u", "x", "pi", "lam_lbu", "lam_ubu", "lam_lbx", "lam_ubx", "lam_lg", "lam_ug")
QP_DATA_FUNCTION = "nmpc_gn_qp"  #: (w, p, abs_lam) -> (H, g, A, con, f), generated into the same library


def casadi_hpipm_flags() -> tuple[str, ...]:
    """Compiler and linker flags for HPIPM and BLASFEO as the installed CasADi ships them."""
    root = Path(ca.__file__).resolve().parent
    if not (root / "libhpipm.so").exists() or not (root / "include" / "hpipm_d_ocp_qp_ipm.h").exists():
        raise RuntimeError(f"this CasADi ({root}) ships no libhpipm.so with its headers: the direct HPIPM path "
                           f"cannot be built (use the conic path: GaussNewtonOptions(direct_hpipm=False))")
    return (f"-I{root / 'include'}", f"-L{root}", f"-Wl,-rpath,{root}", "-lhpipm", "-lblasfeo")


C_SOURCE = r"""
/* ---- flexbee_opt.control.hpipm_rti: the QP data above, solved by HPIPM, in one call ---- */
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_sol.h"

#define FB_NDATA 16
#define FB_NSOL 9
enum {FB_A, FB_B, FB_b, FB_Q, FB_S, FB_R, FB_q, FB_r, FB_C, FB_D, FB_lg, FB_ug, FB_lbx, FB_ubx, FB_lbu, FB_ubu};
enum {FB_u, FB_x, FB_pi, FB_lbu_l, FB_ubu_l, FB_lbx_l, FB_ubx_l, FB_lg_l, FB_ug_l};

typedef struct {
  int N, n_w, n_g, nnz_h, nnz_a;
  int *nx, *nu, *nbx, *nbu, *ng, *ns;
  const int *data_off, *sol_off;           /* FB_NDATA x (N+1), FB_NSOL x (N+1); -1: absent */
  const int *h_dst, *a_dst, *g_dst, *con_lo, *con_hi, *box_lo, *box_hi, *w_src, *lam_g_src, *lam_x_src;
  const double *a_sign;
  double *data, *sol, *H, *A;
  const casadi_real **arg; casadi_real **res; casadi_int *iw; casadi_real *w;
  void *mem_dim, *mem_qp, *mem_sol, *mem_arg, *mem_ws;
  struct d_ocp_qp_dim dim; struct d_ocp_qp qp; struct d_ocp_qp_sol qp_sol;
  struct d_ocp_qp_ipm_arg ipm_arg; struct d_ocp_qp_ipm_ws ws;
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
  free(m->nx); free(m->data); free(m->sol); free(m->H); free(m->A);
  free(m->arg); free(m->res); free(m->iw); free(m->w);
  free(m->mem_dim); free(m->mem_qp); free(m->mem_sol); free(m->mem_arg); free(m->mem_ws);
  free(m);
}

/* dims: nx, nu, nbx, nbu, ng (N+1 each); idxbx, idxbu: the boxed indices, stage after stage;
   options: iter_max, warm_start (ints), tolerance, mu0 (doubles) */
CASADI_SYMBOL_EXPORT fb_rti *fb_rti_create(int N, int n_w, int n_g, int n_data, int n_sol, const int *dims,
    const int *idxbx, const int *idxbu, const int *data_off, const int *sol_off,
    const int *h_dst, const int *a_dst, const double *a_sign, const int *g_dst, const int *con_lo,
    const int *con_hi, const int *box_lo, const int *box_hi, const int *w_src, const int *lam_g_src,
    const int *lam_x_src, int mode, int iter_max, int warm_start, double tolerance) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  int k, i, off;
  fb_rti *m = fb_alloc(sizeof(fb_rti));
  if (!m) return NULL;
  m->N = N; m->n_w = n_w; m->n_g = n_g;
  m->nx = malloc(6 * (N + 1) * sizeof(int));
  memcpy(m->nx, dims, 5 * (N + 1) * sizeof(int));
  m->nu = m->nx + (N + 1); m->nbx = m->nu + (N + 1); m->nbu = m->nbx + (N + 1); m->ng = m->nbu + (N + 1);
  m->ns = m->ng + (N + 1);
  for (k = 0; k <= N; ++k) m->ns[k] = 0;
  m->data_off = data_off; m->sol_off = sol_off;
  m->h_dst = h_dst; m->a_dst = a_dst; m->a_sign = a_sign; m->g_dst = g_dst; m->con_lo = con_lo;
  m->con_hi = con_hi; m->box_lo = box_lo; m->box_hi = box_hi; m->w_src = w_src;
  m->lam_g_src = lam_g_src; m->lam_x_src = lam_x_src;
  m->nnz_h = (int) nmpc_gn_qp_sparsity_out(0)[2 + nmpc_gn_qp_sparsity_out(0)[1]];
  m->nnz_a = (int) nmpc_gn_qp_sparsity_out(2)[2 + nmpc_gn_qp_sparsity_out(2)[1]];
  m->data = fb_alloc(n_data * sizeof(double));
  m->sol = fb_alloc(n_sol * sizeof(double));
  m->H = fb_alloc(m->nnz_h * sizeof(double));
  m->A = fb_alloc(m->nnz_a * sizeof(double));
  nmpc_gn_qp_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  m->arg = fb_alloc((sz_arg + 3) * sizeof(void *));
  m->res = fb_alloc((sz_res + 5) * sizeof(void *));
  m->iw = fb_alloc((sz_iw + 1) * sizeof(casadi_int));
  m->w = fb_alloc((sz_w + 1) * sizeof(casadi_real));

  m->mem_dim = fb_alloc(d_ocp_qp_dim_memsize(N));
  d_ocp_qp_dim_create(N, &m->dim, m->mem_dim);
  d_ocp_qp_dim_set_all(m->nx, m->nu, m->nbx, m->nbu, m->ng, m->ns, &m->dim);
  m->mem_qp = fb_alloc(d_ocp_qp_memsize(&m->dim));
  d_ocp_qp_create(&m->dim, &m->qp, m->mem_qp);
  m->mem_sol = fb_alloc(d_ocp_qp_sol_memsize(&m->dim));
  d_ocp_qp_sol_create(&m->dim, &m->qp_sol, m->mem_sol);
  m->mem_arg = fb_alloc(d_ocp_qp_ipm_arg_memsize(&m->dim));
  d_ocp_qp_ipm_arg_create(&m->dim, &m->ipm_arg, m->mem_arg);
  d_ocp_qp_ipm_arg_set_default((enum hpipm_mode) mode, &m->ipm_arg);
  d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &m->ipm_arg);
  d_ocp_qp_ipm_arg_set_warm_start(&warm_start, &m->ipm_arg);
  if (tolerance > 0) {
    d_ocp_qp_ipm_arg_set_tol_stat(&tolerance, &m->ipm_arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&tolerance, &m->ipm_arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&tolerance, &m->ipm_arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&tolerance, &m->ipm_arg);
  }
  m->mem_ws = fb_alloc(d_ocp_qp_ipm_ws_memsize(&m->dim, &m->ipm_arg));
  d_ocp_qp_ipm_ws_create(&m->dim, &m->ipm_arg, &m->ws, m->mem_ws);
  if (!m->data || !m->sol || !m->H || !m->A || !m->mem_ws) { fb_rti_free(m); return NULL; }
  for (k = 0, off = 0; k <= N; ++k) {  /* the boxed indices do not change: set once */
    if (m->nbx[k]) d_ocp_qp_set_idxbx(k, (int *) idxbx + off, &m->qp);
    off += m->nbx[k];
  }
  for (k = 0, off = 0; k <= N; ++k) {
    if (m->nbu[k]) d_ocp_qp_set_idxbu(k, (int *) idxbu + off, &m->qp);
    off += m->nbu[k];
  }
  (void) i;
  return m;
}

/* one HPIPM option by its name (d_ocp_qp_ipm_arg_set), then the workspace built again for it */
CASADI_SYMBOL_EXPORT int fb_rti_set_option(fb_rti *m, const char *field, double value, int is_int) {
  int integer = (int) value;
  if (is_int) d_ocp_qp_ipm_arg_set((char *) field, &integer, &m->ipm_arg);
  else d_ocp_qp_ipm_arg_set((char *) field, &value, &m->ipm_arg);
  free(m->mem_ws);
  m->mem_ws = fb_alloc(d_ocp_qp_ipm_ws_memsize(&m->dim, &m->ipm_arg));
  if (!m->mem_ws) return 1;
  d_ocp_qp_ipm_ws_create(&m->dim, &m->ipm_arg, &m->ws, m->mem_ws);
  return 0;
}

#define FB_OFF(piece, k) m->data_off[(piece) * (m->N + 1) + (k)]
#define FB_SOFF(piece, k) m->sol_off[(piece) * (m->N + 1) + (k)]

/* One QP: its data at (w, p, abs_lam), the step, multipliers (CasADi's signs), gradient, constraint
   values and cost. info: status, iterations, seconds of the data, seconds of HPIPM, and HPIPM's
   residuals (stationarity, equality, inequality, complementarity). Returns the data's error code. */
CASADI_SYMBOL_EXPORT int fb_rti_solve(fb_rti *m, const double *w, const double *p, const double *abs_lam,
    const double *lbx, const double *ubx, const double *lbg, const double *ubg, double *grad, double *con,
    double *f, double *step, double *lam_g, double *lam_x, double *info) {
  int i, k, flag, status, iter;
  double *d = m->data, *s = m->sol, t0, t1, t2;
  const int N = m->N;
  t0 = fb_seconds();
  m->arg[0] = w; m->arg[1] = p; m->arg[2] = abs_lam;
  m->res[0] = m->H; m->res[1] = grad; m->res[2] = m->A; m->res[3] = con; m->res[4] = f;
  flag = nmpc_gn_qp(m->arg, m->res, m->iw, m->w, 0);
  if (flag) return flag;
  for (i = 0; i < m->nnz_h; ++i) if (m->h_dst[i] >= 0) d[m->h_dst[i]] = m->H[i];
  for (i = 0; i < m->nnz_a; ++i) if (m->a_dst[i] >= 0) d[m->a_dst[i]] = m->a_sign[i] * m->A[i];
  for (i = 0; i < m->n_w; ++i) d[m->g_dst[i]] = grad[i];
  for (i = 0; i < m->n_g; ++i) {
    d[m->con_lo[i]] = lbg[i] - con[i];
    if (m->con_hi[i] >= 0) d[m->con_hi[i]] = ubg[i] - con[i];
  }
  for (i = 0; i < m->n_w; ++i) if (m->box_lo[i] >= 0) {
    d[m->box_lo[i]] = lbx[i] - w[i];
    d[m->box_hi[i]] = ubx[i] - w[i];
  }
  for (k = 0; k <= N; ++k) {
    if (k < N) {
      d_ocp_qp_set_A(k, d + FB_OFF(FB_A, k), &m->qp);
      d_ocp_qp_set_B(k, d + FB_OFF(FB_B, k), &m->qp);
      d_ocp_qp_set_b(k, d + FB_OFF(FB_b, k), &m->qp);
    }
    d_ocp_qp_set_Q(k, d + FB_OFF(FB_Q, k), &m->qp);
    d_ocp_qp_set_q(k, d + FB_OFF(FB_q, k), &m->qp);
    if (m->nu[k]) {
      d_ocp_qp_set_S(k, d + FB_OFF(FB_S, k), &m->qp);
      d_ocp_qp_set_R(k, d + FB_OFF(FB_R, k), &m->qp);
      d_ocp_qp_set_r(k, d + FB_OFF(FB_r, k), &m->qp);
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
  t1 = fb_seconds();
  d_ocp_qp_ipm_solve(&m->qp, &m->qp_sol, &m->ipm_arg, &m->ws);
  t2 = fb_seconds();
  d_ocp_qp_ipm_get_status(&m->ws, &status);
  d_ocp_qp_ipm_get_iter(&m->ws, &iter);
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
  d_ocp_qp_ipm_get_max_res_stat(&m->ws, info + 4);
  d_ocp_qp_ipm_get_max_res_eq(&m->ws, info + 5);
  d_ocp_qp_ipm_get_max_res_ineq(&m->ws, info + 6);
  d_ocp_qp_ipm_get_max_res_comp(&m->ws, info + 7);
  return 0;
}
"""

INFO_SIZE = 8
#: HPIPM options settable by name (d_ocp_qp_ipm_arg_set), integer ones; the others are real
INTEGER_OPTIONS = ("iter_max", "stat_max", "pred_corr", "cond_pred_corr", "ric_alg", "comp_dual_sol_eq",
                   "comp_res_exit", "comp_res_pred", "split_step", "var_init_scheme", "t_lam_min", "t0_init",
                   "update_fact_exit", "warm_start", "abs_form")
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
    """Index maps from CasADi's stage-ordered QP (sparse H and A, vectors over w and g) to HPIPM's stage blocks."""

    dims: np.ndarray  #: nx, nu, nbx, nbu, ng (5 x (N + 1))
    idxbx: np.ndarray
    idxbu: np.ndarray
    data_off: np.ndarray
    sol_off: np.ndarray
    n_data: int
    n_sol: int
    h_dst: np.ndarray
    a_dst: np.ndarray
    a_sign: np.ndarray
    identity: np.ndarray  #: the A entries of the gap rows' +I on x_{k+1} (not passed: must be 1)
    g_dst: np.ndarray
    con_lo: np.ndarray
    con_hi: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    w_src: np.ndarray
    lam_g_src: np.ndarray
    lam_x_src: np.ndarray
    unboxed: np.ndarray  #: variables without a box: their bounds must stay infinite


def qp_layout(ocp: NmpcOcp, H_sp: ca.Sparsity, A_sp: ca.Sparsity, lbx: np.ndarray, ubx: np.ndarray) -> QpLayout:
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
        for piece, size in (("A", nxn * nxk), ("B", nxn * nuk), ("b", nxn), ("Q", nxk * nxk), ("S", nuk * nxk),
                            ("R", nuk * nuk), ("q", nxk), ("r", nuk), ("C", ng[k] * nxk), ("D", ng[k] * nuk),
                            ("lg", ng[k]), ("ug", ng[k]), ("lbx", nbx[k]), ("ubx", nbx[k]), ("lbu", nbu[k]),
                            ("ubu", nbu[k])):
            data.take(piece, k, size)
        for piece, size in (("u", nuk), ("x", nxk), ("pi", nxn), ("lam_lbu", nbu[k]), ("lam_ubu", nbu[k]),
                            ("lam_lbx", nbx[k]), ("lam_ubx", nbx[k]), ("lam_lg", ng[k]), ("lam_ug", ng[k])):
            sol.take(piece, k, size)
    D, S = data.table, sol.table

    def at(table, pieces, piece, k):
        return table[pieces.index(piece), k]

    # H: block diagonal by stage; Q (x, x), R (u, u), S (u rows, x columns); the x-u block is S' (skipped)
    h_dst = np.full(H_sp.nnz(), -1, dtype=np.int32)
    for n, (i, j) in enumerate(zip(H_sp.row(), H_sp.get_col())):
        k = stage_of[i]
        if stage_of[j] != k:
            raise ValueError(f"the QP Hessian couples stages {stage_of[j]} and {k}: HPIPM needs it block diagonal")
        li, lj = local[i], local[j]
        if not is_input[i] and not is_input[j]:
            h_dst[n] = at(D, DATA_PIECES, "Q", k) + li + lj * nx[k]
        elif is_input[i] and is_input[j]:
            h_dst[n] = at(D, DATA_PIECES, "R", k) + li + lj * nu[k]
        elif is_input[i]:
            h_dst[n] = at(D, DATA_PIECES, "S", k) + li + lj * nu[k]
    # constraint rows: stage k's gap rows (nx[k+1]), then its path rows (ng[k])
    row_stage, row_gap, row_local = np.zeros(ocp.n_g, int), np.zeros(ocp.n_g, bool), np.zeros(ocp.n_g, int)
    start = 0
    for k in range(N):
        row_stage[start:start + nx[k + 1]], row_gap[start:start + nx[k + 1]] = k, True
        row_local[start:start + nx[k + 1]] = np.arange(nx[k + 1])
        start += nx[k + 1]
        row_stage[start:start + ng[k]], row_local[start:start + ng[k]] = k, np.arange(ng[k])
        start += ng[k]
    if start != ocp.n_g:
        raise ValueError(f"the OCP has {ocp.n_g} constraint rows, its structure {start}")
    a_dst = np.full(A_sp.nnz(), -1, dtype=np.int32)
    a_sign = np.ones(A_sp.nnz())
    identity = []
    for n, (r, j) in enumerate(zip(A_sp.row(), A_sp.get_col())):
        k, lr, lj = row_stage[r], row_local[r], local[j]
        if row_gap[r]:
            if stage_of[j] == k + 1 and not is_input[j] and lj == lr:
                identity.append(n)
                continue
            if stage_of[j] != k:
                raise ValueError(f"gap row {r} of stage {k} depends on a variable of stage {stage_of[j]}")
            piece, rows = ("B" if is_input[j] else "A"), nx[k + 1]
            a_sign[n] = -1.0
        else:
            if stage_of[j] != k:
                raise ValueError(f"path row {r} of stage {k} depends on a variable of stage {stage_of[j]}")
            piece, rows = ("D" if is_input[j] else "C"), ng[k]
        a_dst[n] = at(D, DATA_PIECES, piece, k) + lr + lj * rows
    if len(identity) != sum(nx[1:]):
        raise ValueError(f"expected a +I on x_(k+1) in every gap row, found {len(identity)} of {sum(nx[1:])}")
    g_dst = np.array([at(D, DATA_PIECES, "r" if is_input[i] else "q", stage_of[i]) + local[i]
                      for i in range(ocp.n_w)], dtype=np.int32)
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
    return QpLayout(dims=dims, idxbx=np.array(idxbx, dtype=np.int32), idxbu=np.array(idxbu, dtype=np.int32),
                    data_off=np.ascontiguousarray(D), sol_off=np.ascontiguousarray(S), n_data=data.size,
                    n_sol=sol.size, h_dst=h_dst, a_dst=a_dst, a_sign=a_sign, identity=np.array(identity),
                    g_dst=g_dst, con_lo=con_lo, con_hi=con_hi, box_lo=box_lo, box_hi=box_hi, w_src=w_src,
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
    data_seconds: float  #: the QP data and its scatter into HPIPM's blocks
    hpipm_seconds: float  #: HPIPM's solve alone
    residuals: np.ndarray  #: HPIPM's stationarity, equality, inequality, complementarity


def _pointer(array: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(array.ctypes.data)


class DirectHpipm:
    """The QP data Function and HPIPM of one compiled library, called once per QP through ctypes."""

    def __init__(self, library: Path, ocp: NmpcOcp, H_sp: ca.Sparsity, A_sp: ca.Sparsity, lbx: np.ndarray,
                 ubx: np.ndarray, *, mode: str, iter_max: int, tolerance: float | None, warm_start: int = 0):
        if mode not in HPIPM_MODES:
            raise ValueError(f"hpipm_mode must be one of {sorted(HPIPM_MODES)}, got {mode!r}")
        self.layout = layout = qp_layout(ocp, H_sp, A_sp, lbx, ubx)
        self.n_w, self.n_g = ocp.n_w, ocp.n_g
        self._lib = ctypes.CDLL(str(library))
        create, solve, self._free = self._lib.fb_rti_create, self._lib.fb_rti_solve, self._lib.fb_rti_free
        create.restype, create.argtypes = ctypes.c_void_p, [ctypes.c_int] * 5 + [ctypes.c_void_p] * 16 + [
            ctypes.c_int] * 3 + [ctypes.c_double]
        solve.restype, solve.argtypes = ctypes.c_int, [ctypes.c_void_p] * 15
        self._free.restype, self._free.argtypes = None, [ctypes.c_void_p]
        arrays = [layout.dims, layout.idxbx, layout.idxbu, layout.data_off, layout.sol_off, layout.h_dst,
                  layout.a_dst, layout.a_sign, layout.g_dst, layout.con_lo, layout.con_hi, layout.box_lo,
                  layout.box_hi, layout.w_src, layout.lam_g_src, layout.lam_x_src]
        self._keep = [np.ascontiguousarray(a, dtype=np.float64 if a.dtype.kind == "f" else np.int32) for a in arrays]
        self._handle = create(ocp.N, ocp.n_w, ocp.n_g, layout.n_data, layout.n_sol,
                              *[_pointer(a) for a in self._keep], HPIPM_MODES[mode], int(iter_max), int(warm_start),
                              float(tolerance) if tolerance is not None else -1.0)
        if not self._handle:
            raise RuntimeError("HPIPM's workspace could not be allocated")
        self._handle = ctypes.c_void_p(self._handle)
        self._solve = solve
        self._set = self._lib.fb_rti_set_option
        self._set.restype, self._set.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_double,
                                                               ctypes.c_int]

    def set_option(self, name: str, value: float) -> None:
        """One of HPIPM's options by its name (INTEGER_OPTIONS, REAL_OPTIONS)."""
        if name not in INTEGER_OPTIONS + REAL_OPTIONS:
            raise ValueError(f"unknown HPIPM option {name!r}; known: {sorted(INTEGER_OPTIONS + REAL_OPTIONS)}")
        if self._set(self._handle, name.encode(), float(value), int(name in INTEGER_OPTIONS)):
            raise RuntimeError("HPIPM's workspace could not be allocated")

    def __del__(self):
        handle = getattr(self, "_handle", None)
        if handle:
            self._free(handle)
            self._handle = None

    def solve(self, w: np.ndarray, p: np.ndarray, abs_lam: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
              lbg: np.ndarray, ubg: np.ndarray) -> QpSolution:
        inputs = [np.ascontiguousarray(a, dtype=np.float64) for a in (w, p, abs_lam, lbx, ubx, lbg, ubg)]
        if np.any(np.isfinite(inputs[3][self.layout.unboxed])) or np.any(np.isfinite(inputs[4][self.layout.unboxed])):
            raise ValueError("a variable the QP was built without a bound on got a finite bound: rebuild the solver "
                             "with bounds of that pattern")
        grad, con, f = np.empty(self.n_w), np.empty(self.n_g), np.empty(1)
        step, lam_g, lam_x, info = np.empty(self.n_w), np.empty(self.n_g), np.empty(self.n_w), np.empty(INFO_SIZE)
        flag = self._solve(self._handle, *[_pointer(a) for a in inputs],
                           *[_pointer(a) for a in (grad, con, f, step, lam_g, lam_x, info)])
        if flag:
            raise RuntimeError(f"the QP data function failed (code {flag})")
        return QpSolution(step=step, lam_g=lam_g, lam_x=lam_x, grad=grad, con=con, f=float(f[0]), status=int(info[0]),
                          iterations=int(info[1]), data_seconds=float(info[2]), hpipm_seconds=float(info[3]),
                          residuals=info[4:8].copy())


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
