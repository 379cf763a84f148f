/* speedmpc_qp: dense primal-dual interior-point QP solver with eliminated slacks (see speedmpc_qp.h). */
#define _POSIX_C_SOURCE 199309L
#include "speedmpc_qp.h"

#include <math.h>
#include <string.h>
#include <time.h>

enum { N = SPEEDMPC_QP_N, M = SPEEDMPC_QP_M };

static const double STEP_TO_BOUNDARY = 0.995;
static const double INITIAL_GAP = 1.0;
/* In an ill-conditioned Newton system rounding can floor stationarity above the tolerance, and the
 * iterates then drift until their steps collapse (below STALL_STEP) or turn NaN. The solve keeps the
 * best acceptable iterate it met (complementarity converged, stationarity within ACCEPTABLE times the
 * tolerance) and ends with it where it would otherwise fail (stall, NaN, iteration cap). */
static const double STALL_STEP = 1e-8;
static const double ACCEPTABLE = 100.0;

double speedmpc_qp_clock(void) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)now.tv_sec + 1e-9 * (double)now.tv_nsec;
}

/* y = A x over the rows' nonzero ranges */
static void rows_times(const speedmpc_qp_data *qp, const double *x, double *y) {
    for (int i = 0; i < M; ++i) {
        if (qp->mirror[i]) {
            y[i] = -y[i - 1];
            continue;
        }
        const double *a = qp->A + (long)i * N;
        double sum = 0.0;
        for (int j = qp->row_first[i]; j < qp->row_length[i]; ++j) sum += a[j] * x[j];
        y[i] = sum;
    }
}

/* The weight of row i's products in a sum over rows: y_i, less y_{i+1} if row i+1 mirrors it. */
static double merged(const speedmpc_qp_data *qp, const double *y, int i) {
    return i + 1 < M && qp->mirror[i + 1] ? y[i] - y[i + 1] : y[i];
}

/* x += A' y */
static void add_rows_transposed(const speedmpc_qp_data *qp, const double *y, double *x) {
    for (int i = 0; i < M; ++i) {
        if (qp->mirror[i]) continue;
        const double *a = qp->A + (long)i * N;
        const double yi = merged(qp, y, i);
        if (yi == 0.0) continue;
        for (int j = qp->row_first[i]; j < qp->row_length[i]; ++j) x[j] += a[j] * yi;
    }
}

/* In-place Cholesky of the lower triangle of a row-major n x n matrix; 0 on success. A pivot that
 * rounding (near-dependent active rows at a tight tolerance) leaves below PIVOT_FLOOR of its
 * diagonal entry is raised to that floor, so a matrix positive definite in exact arithmetic factors. */
static int cholesky(double *L) {
    static const double PIVOT_FLOOR = 1e-13;
    for (int j = 0; j < N; ++j) {
        double *row_j = L + (long)j * N;
        const double entry = row_j[j];
        double diagonal = entry;
        for (int k = 0; k < j; ++k) diagonal -= row_j[k] * row_j[k];
        if (!isfinite(diagonal) || !(entry > 0.0)) return 1;
        if (diagonal < PIVOT_FLOOR * entry) diagonal = PIVOT_FLOOR * entry;
        diagonal = sqrt(diagonal);
        row_j[j] = diagonal;
        for (int i = j + 1; i < N; ++i) {
            double *row_i = L + (long)i * N;
            double value = row_i[j];
            for (int k = 0; k < j; ++k) value -= row_i[k] * row_j[k];
            row_i[j] = value / diagonal;
        }
    }
    return 0;
}

static void cholesky_solve(const double *L, double *x) {
    for (int i = 0; i < N; ++i) {
        const double *row = L + (long)i * N;
        double value = x[i];
        for (int k = 0; k < i; ++k) value -= row[k] * x[k];
        x[i] = value / row[i];
    }
    for (int i = N - 1; i >= 0; --i) {
        double value = x[i];
        for (int k = i + 1; k < N; ++k) value -= L[(long)k * N + i] * x[k];
        x[i] = value / L[(long)i * N + i];
    }
}

/* Factor the reduced Newton matrix H + A' diag(w_reduced) A + diag(zl/tl + zu/tu) at the iterate. */
static int factor(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp) {
    for (int i = 0; i < M; ++i) {
        ws->w[i] = ws->iterate.lam[i] / ws->iterate.t[i];
        ws->D[i] = 2.0 * qp->rho2[i] + ws->w[i] + ws->iterate.nu[i] / ws->iterate.s[i];
        ws->w_reduced[i] = ws->w[i] * (2.0 * qp->rho2[i] + ws->iterate.nu[i] / ws->iterate.s[i]) / ws->D[i];
    }
    for (int a = 0; a < N; ++a)
        for (int b = 0; b <= a; ++b) ws->L[(long)a * N + b] = qp->H[(long)a * N + b];
    for (int i = 0; i < M; ++i) {
        if (qp->mirror[i]) continue;
        const double *row = qp->A + (long)i * N;
        /* a mirrored row adds the same a a' with its own weight */
        const double weight = ws->w_reduced[i] + (i + 1 < M && qp->mirror[i + 1] ? ws->w_reduced[i + 1] : 0.0);
        const int first = qp->row_first[i];
        for (int a = first; a < qp->row_length[i]; ++a) {
            const double scaled = weight * row[a];
            double *target = ws->L + (long)a * N;
            for (int b = first; b <= a; ++b) target[b] += scaled * row[b];
        }
    }
    for (int j = 0; j < N; ++j)
        ws->L[(long)j * N + j] += ws->iterate.zl[j] / ws->iterate.tl[j] + ws->iterate.zu[j] / ws->iterate.tu[j];
    return cholesky(ws->L);
}

/* Newton direction for the residuals in ws->r_* (factorization current); results in the given arrays. */
static void direction(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp, double *dd, double *ds, double *dlam,
                      double *dnu, double *dzl, double *dzu) {
    for (int i = 0; i < M; ++i) {
        const double rho_rhs = -ws->r_s[i] - ws->r_lam[i] / ws->iterate.t[i] - ws->r_nu[i] / ws->iterate.s[i];
        ws->scratch[i] = ws->r_lam[i] / ws->iterate.t[i] + ws->w[i] * rho_rhs / ws->D[i];
        ds[i] = rho_rhs; /* completed below */
    }
    for (int j = 0; j < N; ++j)
        ws->rhs[j] = -ws->r_d[j] - ws->r_zl[j] / ws->iterate.tl[j] + ws->r_zu[j] / ws->iterate.tu[j];
    add_rows_transposed(qp, ws->scratch, ws->rhs);
    memcpy(dd, ws->rhs, sizeof(double) * N);
    cholesky_solve(ws->L, dd);
    rows_times(qp, dd, ws->Ad);
    for (int i = 0; i < M; ++i) {
        ds[i] = (ds[i] + ws->w[i] * ws->Ad[i]) / ws->D[i];
        dlam[i] = (-ws->r_lam[i] - ws->iterate.lam[i] * (ds[i] - ws->Ad[i])) / ws->iterate.t[i];
        dnu[i] = (-ws->r_nu[i] - ws->iterate.nu[i] * ds[i]) / ws->iterate.s[i];
    }
    for (int j = 0; j < N; ++j) {
        dzl[j] = (-ws->r_zl[j] - ws->iterate.zl[j] * dd[j]) / ws->iterate.tl[j];
        dzu[j] = (-ws->r_zu[j] + ws->iterate.zu[j] * dd[j]) / ws->iterate.tu[j];
    }
}

static double max_step(const double *value, const double *change, int n, double step) {
    for (int i = 0; i < n; ++i)
        if (change[i] < 0.0 && -value[i] / change[i] < step) step = -value[i] / change[i];
    return step;
}

/* Largest primal and dual steps in [0, 1] keeping t, s, tl, tu and the multipliers nonnegative. */
static void step_lengths(const speedmpc_qp_workspace *ws, const double *dd, const double *ds, const double *dlam,
                         const double *dnu, const double *dzl, const double *dzu, const double *Ad, double *primal,
                         double *dual) {
    double p = 1.0, q = 1.0;
    for (int i = 0; i < M; ++i) {
        const double dt = ds[i] - Ad[i];
        if (dt < 0.0 && -ws->iterate.t[i] / dt < p) p = -ws->iterate.t[i] / dt;
    }
    p = max_step(ws->iterate.s, ds, M, p);
    for (int j = 0; j < N; ++j) {
        if (dd[j] < 0.0 && -ws->iterate.tl[j] / dd[j] < p) p = -ws->iterate.tl[j] / dd[j];
        if (dd[j] > 0.0 && ws->iterate.tu[j] / dd[j] < p) p = ws->iterate.tu[j] / dd[j];
    }
    q = max_step(ws->iterate.lam, dlam, M, q);
    q = max_step(ws->iterate.nu, dnu, M, q);
    q = max_step(ws->iterate.zl, dzl, N, q);
    q = max_step(ws->iterate.zu, dzu, N, q);
    *primal = p;
    *dual = q;
}

static double complementarity(const speedmpc_qp_workspace *ws) {
    double sum = 0.0;
    for (int i = 0; i < M; ++i) sum += ws->iterate.lam[i] * ws->iterate.t[i] + ws->iterate.nu[i] * ws->iterate.s[i];
    for (int j = 0; j < N; ++j) sum += ws->iterate.zl[j] * ws->iterate.tl[j] + ws->iterate.zu[j] * ws->iterate.tu[j];
    return sum / (double)(2 * (M + N));
}

/* Stationarity residuals at the iterate; returns their infinity norm. */
static double stationarity(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp) {
    double norm = 0.0;
    for (int a = 0; a < N; ++a) {
        const double *row = qp->H + (long)a * N;
        double value = qp->g[a] - ws->iterate.zl[a] + ws->iterate.zu[a];
        for (int b = 0; b < N; ++b) value += row[b] * ws->iterate.d[b];
        ws->r_d[a] = value;
    }
    add_rows_transposed(qp, ws->iterate.lam, ws->r_d);
    for (int a = 0; a < N; ++a) norm = fmax(norm, fabs(ws->r_d[a]));
    for (int i = 0; i < M; ++i) {
        ws->r_s[i] = qp->rho1[i] + 2.0 * qp->rho2[i] * ws->iterate.s[i] - ws->iterate.lam[i] - ws->iterate.nu[i];
        norm = fmax(norm, fabs(ws->r_s[i]));
    }
    return norm;
}

static void primal_slacks(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp) {
    rows_times(qp, ws->iterate.d, ws->Ad);
    for (int i = 0; i < M; ++i) ws->iterate.t[i] = ws->iterate.s[i] - qp->c[i] - ws->Ad[i];
    for (int j = 0; j < N; ++j) {
        ws->iterate.tl[j] = ws->iterate.d[j] - qp->lb[j];
        ws->iterate.tu[j] = qp->ub[j] - ws->iterate.d[j];
    }
}

static void initialise(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp) {
    for (int j = 0; j < N; ++j) {
        const double margin = 0.1 * (qp->ub[j] - qp->lb[j]);
        double value = 0.0;
        if (value < qp->lb[j] + margin) value = qp->lb[j] + margin;
        if (value > qp->ub[j] - margin) value = qp->ub[j] - margin;
        ws->iterate.d[j] = value;
        ws->iterate.zl[j] = ws->iterate.zu[j] = INITIAL_GAP;
    }
    rows_times(qp, ws->iterate.d, ws->Ad);
    for (int i = 0; i < M; ++i) {
        const double violation = qp->c[i] + ws->Ad[i];
        ws->iterate.s[i] = (violation > 0.0 ? violation : 0.0) + INITIAL_GAP;
        ws->iterate.lam[i] = ws->iterate.nu[i] = INITIAL_GAP;
    }
    primal_slacks(ws, qp);
}

static double model_objective(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp) {
    double value = 0.0;
    for (int a = 0; a < N; ++a) {
        const double *row = qp->H + (long)a * N;
        double hd = 0.0;
        for (int b = 0; b < N; ++b) hd += row[b] * ws->iterate.d[b];
        value += ws->iterate.d[a] * (0.5 * hd + qp->g[a]);
    }
    rows_times(qp, ws->iterate.d, ws->Ad);
    for (int i = 0; i < M; ++i) {
        double violation = qp->c[i] + ws->Ad[i];
        if (violation < 0.0) violation = 0.0;
        value += qp->rho1[i] * violation + qp->rho2[i] * violation * violation;
    }
    return value;
}

/* The model's objective and the factorization (for speedmpc_qp_sensitivity) at the solution. */
static int finish(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp) {
    ws->objective = model_objective(ws, qp);
    if (factor(ws, qp)) return SPEEDMPC_QP_NOT_POSITIVE_DEFINITE;
    return SPEEDMPC_QP_SOLVED;
}

/* A solve about to fail with status ends with the best acceptable iterate instead, if it met one
 * (best: its stationarity, infinite for none). */
static int fail(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp, double best, int status) {
    if (!(best < INFINITY)) return status;
    ws->iterate = ws->best;
    return finish(ws, qp);
}

int speedmpc_qp_solve(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp, int max_iter, double tolerance,
                      double deadline) {
    initialise(ws, qp);
    ws->iterations = 0;
    /* the tolerance is relative to the size of the gradient and of the penalty weights */
    double scale = 1.0;
    for (int j = 0; j < N; ++j) scale = fmax(scale, fabs(qp->g[j]));
    for (int i = 0; i < M; ++i) scale = fmax(scale, qp->rho1[i]);
    double best = INFINITY;
    for (;;) {
        const double residual = stationarity(ws, qp);
        const double mu = complementarity(ws);
        if (!(isfinite(residual) && isfinite(mu))) return fail(ws, qp, best, SPEEDMPC_QP_NOT_FINITE);
        if (residual <= tolerance * scale && mu <= tolerance * scale) break;
        if (mu <= tolerance * scale && residual <= ACCEPTABLE * tolerance * scale && residual < best) {
            ws->best = ws->iterate;
            best = residual;
        }
        if (ws->iterations == max_iter) return fail(ws, qp, best, SPEEDMPC_QP_ITERATION_CAP);
        if (deadline > 0.0 && speedmpc_qp_clock() > deadline) return SPEEDMPC_QP_DEADLINE;
        ws->iterations += 1;
        if (factor(ws, qp)) return SPEEDMPC_QP_NOT_POSITIVE_DEFINITE;
        /* predictor */
        for (int i = 0; i < M; ++i) {
            ws->r_lam[i] = ws->iterate.lam[i] * ws->iterate.t[i];
            ws->r_nu[i] = ws->iterate.nu[i] * ws->iterate.s[i];
        }
        for (int j = 0; j < N; ++j) {
            ws->r_zl[j] = ws->iterate.zl[j] * ws->iterate.tl[j];
            ws->r_zu[j] = ws->iterate.zu[j] * ws->iterate.tu[j];
        }
        direction(ws, qp, ws->dd_aff, ws->ds_aff, ws->dlam_aff, ws->dnu_aff, ws->dzl_aff, ws->dzu_aff);
        double primal, dual;
        step_lengths(ws, ws->dd_aff, ws->ds_aff, ws->dlam_aff, ws->dnu_aff, ws->dzl_aff, ws->dzu_aff, ws->Ad,
                     &primal, &dual);
        double mu_affine = 0.0;
        for (int i = 0; i < M; ++i) {
            const double dt = ws->ds_aff[i] - ws->Ad[i];
            mu_affine += (ws->iterate.lam[i] + dual * ws->dlam_aff[i]) * (ws->iterate.t[i] + primal * dt);
            mu_affine += (ws->iterate.nu[i] + dual * ws->dnu_aff[i]) * (ws->iterate.s[i] + primal * ws->ds_aff[i]);
        }
        for (int j = 0; j < N; ++j) {
            mu_affine += (ws->iterate.zl[j] + dual * ws->dzl_aff[j]) * (ws->iterate.tl[j] + primal * ws->dd_aff[j]);
            mu_affine += (ws->iterate.zu[j] + dual * ws->dzu_aff[j]) * (ws->iterate.tu[j] - primal * ws->dd_aff[j]);
        }
        mu_affine /= (double)(2 * (M + N));
        const double ratio = mu_affine / mu;
        const double sigma = ratio * ratio * ratio;
        /* corrector: the affine step's second-order term and the centring target */
        for (int i = 0; i < M; ++i) {
            const double dt = ws->ds_aff[i] - ws->Ad[i];
            ws->r_lam[i] += dt * ws->dlam_aff[i] - sigma * mu;
            ws->r_nu[i] += ws->ds_aff[i] * ws->dnu_aff[i] - sigma * mu;
        }
        for (int j = 0; j < N; ++j) {
            ws->r_zl[j] += ws->dd_aff[j] * ws->dzl_aff[j] - sigma * mu;
            ws->r_zu[j] += -ws->dd_aff[j] * ws->dzu_aff[j] - sigma * mu;
        }
        direction(ws, qp, ws->dd, ws->ds, ws->dlam, ws->dnu, ws->dzl, ws->dzu);
        step_lengths(ws, ws->dd, ws->ds, ws->dlam, ws->dnu, ws->dzl, ws->dzu, ws->Ad, &primal, &dual);
        if (primal < STALL_STEP && dual < STALL_STEP) return fail(ws, qp, best, SPEEDMPC_QP_ITERATION_CAP);
        primal = fmin(1.0, STEP_TO_BOUNDARY * primal);
        dual = fmin(1.0, STEP_TO_BOUNDARY * dual);
        /* t, tl and tu move with the step (recomputing them from d and s could round a tiny one below 0) */
        for (int j = 0; j < N; ++j) {
            ws->iterate.d[j] += primal * ws->dd[j];
            ws->iterate.tl[j] += primal * ws->dd[j];
            ws->iterate.tu[j] -= primal * ws->dd[j];
            ws->iterate.zl[j] += dual * ws->dzl[j];
            ws->iterate.zu[j] += dual * ws->dzu[j];
        }
        for (int i = 0; i < M; ++i) {
            ws->iterate.t[i] += primal * (ws->ds[i] - ws->Ad[i]);
            ws->iterate.s[i] += primal * ws->ds[i];
            ws->iterate.lam[i] += dual * ws->dlam[i];
            ws->iterate.nu[i] += dual * ws->dnu[i];
        }
    }
    return finish(ws, qp);
}

void speedmpc_qp_sensitivity(speedmpc_qp_workspace *ws, const speedmpc_qp_data *qp, const double *dg,
                             const double *dc, double *dd) {
    /* residuals the perturbation leaves at the solution: stationarity dg, complementarity -lam dc */
    for (int j = 0; j < N; ++j) {
        ws->r_d[j] = dg[j];
        ws->r_zl[j] = ws->r_zu[j] = 0.0;
    }
    for (int i = 0; i < M; ++i) {
        ws->r_s[i] = 0.0;
        ws->r_nu[i] = 0.0;
        ws->r_lam[i] = -ws->iterate.lam[i] * dc[i];
    }
    direction(ws, qp, dd, ws->ds, ws->dlam, ws->dnu, ws->dzl, ws->dzu);
}
