/*
 * speedmpc_qp: a dense primal-dual interior-point QP solver (Mehrotra predictor-corrector) for
 *
 *   min  1/2 d'H d + g'd + sum_i rho1_i s_i + rho2_i s_i^2
 *   s.t. c_i + a_i'd <= s_i,  s_i >= 0,  lb <= d <= ub,
 *
 * with n variables d and m soft rows. The slacks s are eliminated from every Newton system, so
 * each iteration factors one n x n matrix H + A' W A + D (Cholesky). Rows are stored densely
 * (row-major) with, per row, the range of columns that may be nonzero; a row flagged as the
 * mirror of the row before it (a_i = -a_{i-1}, e.g. the upper and lower bound of one quantity)
 * shares that row's products.
 * All memory is the caller's (speedmpc_qp_workspace); no call allocates.
 */
#ifndef SPEEDMPC_QP_H
#define SPEEDMPC_QP_H

#include "speedmpc_problem.h"

#define SPEEDMPC_QP_N SPEEDMPC_HORIZON
#define SPEEDMPC_QP_M SPEEDMPC_N_C

enum speedmpc_qp_status {
    SPEEDMPC_QP_SOLVED = 0,
    SPEEDMPC_QP_ITERATION_CAP = 1,
    SPEEDMPC_QP_NOT_FINITE = 2,
    SPEEDMPC_QP_NOT_POSITIVE_DEFINITE = 3,
    SPEEDMPC_QP_DEADLINE = 4
};

typedef struct {
    double H[SPEEDMPC_QP_N * SPEEDMPC_QP_N]; /* symmetric, row-major (both triangles) */
    double g[SPEEDMPC_QP_N];
    double A[SPEEDMPC_QP_M * SPEEDMPC_QP_N]; /* row-major */
    int row_first[SPEEDMPC_QP_M];            /* columns < row_first[i] of row i are zero */
    int row_length[SPEEDMPC_QP_M];           /* columns >= row_length[i] of row i are zero */
    int mirror[SPEEDMPC_QP_M];               /* 1: row i is -(row i-1), its other fields unused */
    double c[SPEEDMPC_QP_M];
    const double *rho1, *rho2;               /* per row, >= 0 */
    double lb[SPEEDMPC_QP_N], ub[SPEEDMPC_QP_N];
} speedmpc_qp_data;

/* A primal-dual point: the step d, the slacks s, the gaps t (rows), tl and tu (bounds) and their
 * multipliers lam, nu, zl and zu. */
typedef struct {
    double d[SPEEDMPC_QP_N], s[SPEEDMPC_QP_M];
    double lam[SPEEDMPC_QP_M], nu[SPEEDMPC_QP_M], zl[SPEEDMPC_QP_N], zu[SPEEDMPC_QP_N];
    double t[SPEEDMPC_QP_M], tl[SPEEDMPC_QP_N], tu[SPEEDMPC_QP_N];
} speedmpc_qp_iterate;

typedef struct {
    speedmpc_qp_iterate iterate; /* the solution once solved */
    speedmpc_qp_iterate best;    /* the best acceptable iterate met (see speedmpc_qp_solve) */
    /* the Newton system of the last iteration: its Cholesky factor and row weights */
    double L[SPEEDMPC_QP_N * SPEEDMPC_QP_N];
    double w[SPEEDMPC_QP_M], D[SPEEDMPC_QP_M], w_reduced[SPEEDMPC_QP_M];
    /* residuals and directions */
    double r_d[SPEEDMPC_QP_N], r_s[SPEEDMPC_QP_M], r_lam[SPEEDMPC_QP_M], r_nu[SPEEDMPC_QP_M];
    double r_zl[SPEEDMPC_QP_N], r_zu[SPEEDMPC_QP_N];
    double dd[SPEEDMPC_QP_N], ds[SPEEDMPC_QP_M], dlam[SPEEDMPC_QP_M], dnu[SPEEDMPC_QP_M];
    double dzl[SPEEDMPC_QP_N], dzu[SPEEDMPC_QP_N];
    double dd_aff[SPEEDMPC_QP_N], ds_aff[SPEEDMPC_QP_M], dlam_aff[SPEEDMPC_QP_M], dnu_aff[SPEEDMPC_QP_M];
    double dzl_aff[SPEEDMPC_QP_N], dzu_aff[SPEEDMPC_QP_N];
    double rhs[SPEEDMPC_QP_N], Ad[SPEEDMPC_QP_M], scratch[SPEEDMPC_QP_M];
    int iterations;
    double objective; /* of the model at the solution, slacks included */
} speedmpc_qp_workspace;

/* Solve; returns an enum speedmpc_qp_status. Stops at max_iter iterations, or, if
 * deadline > 0, when speedmpc_qp_clock() passes it (seconds, the clock's own epoch), or when its
 * steps collapse (a stall in rounding). Where it would fail by the cap, a stall or a NaN, it ends
 * SOLVED with the best acceptable iterate it met instead (complementarity converged, stationarity
 * within 100 times the tolerance: the floor rounding leaves on an ill-conditioned QP), if any. */
int speedmpc_qp_solve(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp, int max_iter, double tolerance,
                      double deadline);

/* First-order change of the last solution when g changes by dg and c by dc (the tangential
 * predictor from the last factorization): writes the change of d into dd. */
void speedmpc_qp_sensitivity(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp, const double *dg,
                             const double *dc, double *dd);

/* A monotonic clock [s]. */
double speedmpc_qp_clock(void);

#endif
