/*
 * speedmpc controller step (see speedmpc.h): parameters and reference shaping, warm start, the
 * linearisation of the rollout, the condensed Gauss-Newton QP, the line search on the merit
 * function, the SQP and RTI loops, the deadline, and the shifted-plan fallback.
 */
#include "speedmpc.h"
#include "speedmpc_stage.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

enum { N = SPEEDMPC_HORIZON, NY_V = SPEEDMPC_HORIZON + 1, NY_E = 2 * SPEEDMPC_HORIZON + 1 };

static const char *const status_names[SPEEDMPC_N_STATUSES] = SPEEDMPC_STATUS_NAMES;
static int row_first_c[SPEEDMPC_N_C], row_length_c[SPEEDMPC_N_C], row_first_r[SPEEDMPC_N_R],
    row_length_r[SPEEDMPC_N_R];

const char *speedmpc_status_name(int status) {
    return status >= 0 && status < SPEEDMPC_N_STATUSES ? status_names[status] : "unknown";
}

void speedmpc_last_parameters(const speedmpc_workspace *ws, double *p) { memcpy(p, ws->p, sizeof ws->p); }

int speedmpc_plan(const speedmpc_workspace *ws, double *efforts) {
    memcpy(efforts, ws->plan, sizeof ws->plan);
    return ws->has_plan;
}

unsigned long speedmpc_workspace_size(void) { return (unsigned long)sizeof(speedmpc_workspace); }

/* The range [first, length) of the efforts a row of a linear map in y can depend on: the speeds
 * v_k depend on e_0 .. e_{k-1}, an effort e_j on itself. */
static void row_extents(const int *row_start, const int *column, int rows, int *first, int *length) {
    for (int i = 0; i < rows; ++i) {
        int lowest = N, longest = 0;
        for (int k = row_start[i]; k < row_start[i + 1]; ++k) {
            const int col = column[k];
            if (col < NY_V) {
                if (col > 0) lowest = 0;
                if (col > longest) longest = col;
            } else if (col < NY_E) {
                if (col - NY_V < lowest) lowest = col - NY_V;
                if (col - NY_V + 1 > longest) longest = col - NY_V + 1;
            }
        }
        first[i] = lowest < longest ? lowest : 0;
        length[i] = longest;
    }
}

/* 1 where soft row i is the negative of row i-1 in y (same columns, values negated). */
static int mirrors_previous(int i) {
    if (i == 0) return 0;
    const int *start = speedmpc_c_row_start;
    const int length = start[i + 1] - start[i];
    if (length != start[i] - start[i - 1]) return 0;
    for (int k = 0; k < length; ++k) {
        const int a = start[i - 1] + k, b = start[i] + k;
        if (speedmpc_c_column[a] != speedmpc_c_column[b] || speedmpc_c_value[a] != -speedmpc_c_value[b]) return 0;
    }
    return 1;
}

int speedmpc_init(speedmpc_workspace *ws) {
    memset(ws, 0, sizeof *ws);
    row_extents(speedmpc_c_row_start, speedmpc_c_column, SPEEDMPC_N_C, row_first_c, row_length_c);
    row_extents(speedmpc_r_row_start, speedmpc_r_column, SPEEDMPC_N_R, row_first_r, row_length_r);
    memcpy(ws->qp.row_first, row_first_c, sizeof row_first_c);
    memcpy(ws->qp.row_length, row_length_c, sizeof row_length_c);
    /* a mirror's own mirror would chain the merged products: only pairs are merged */
    for (int i = 0; i < SPEEDMPC_N_C; ++i) ws->qp.mirror[i] = mirrors_previous(i) && !(i > 0 && ws->qp.mirror[i - 1]);
    ws->qp.rho1 = speedmpc_rho1;
    ws->qp.rho2 = speedmpc_rho2;
    ws->initialised = 1;
    return 0;
}

void speedmpc_reset(speedmpc_workspace *ws) {
    ws->has_plan = 0;
    ws->plan_age = 0;
    ws->prepared = 0;
    ws->has_prediction = 0;
}

static int all_finite(const double *values, int n) {
    for (int i = 0; i < n; ++i)
        if (!isfinite(values[i])) return 0;
    return 1;
}

/* Rate-limit the previewed reference: reachable from the speed and braking ahead of drops. */
static void shape_reference(double speed, double *ref) {
    const double ts = SPEEDMPC_SAMPLE_TIME;
    if (!(all_finite(ref, N + 1) && isfinite(speed))) return;
    for (int k = N - 1; k >= 0; --k) {
        const double later = ref[k + 1] + SPEEDMPC_SHAPING_DECEL * ts;
        if (later < ref[k]) ref[k] = later;
    }
    ref[0] = speed;
    for (int k = 1; k <= N; ++k) {
        const double low = ref[k - 1] - SPEEDMPC_SHAPING_DECEL * ts, high = ref[k - 1] + SPEEDMPC_SHAPING_ACCEL * ts;
        const double value = ref[k] > low ? ref[k] : low;
        ref[k] = value < high ? value : high;
    }
}

void speedmpc_parameters(const speedmpc_input *in, double *p) {
    double *ref = p + SPEEDMPC_P_V_REF, *limit = p + SPEEDMPC_P_V_LIM;
    p[SPEEDMPC_P_X0] = in->speed;
    p[SPEEDMPC_P_X0 + 1] = in->load;
    p[SPEEDMPC_P_EFFORT_PREV] = in->previous_throttle - in->previous_brake;
    p[SPEEDMPC_P_PAYLOAD] = in->payload;
    p[SPEEDMPC_P_GEAR] = (double)in->gear;
    /* the shift speeds of the whole plan at the throttle applied last: the parameters are a function
     * of the measurement alone, so that every solver of the step solves the same problem */
    const double schedule = in->previous_throttle > 0.0 ? in->previous_throttle : 0.0;
    for (int k = 0; k < N; ++k) {
        p[SPEEDMPC_P_GRADE + k] = SPEEDMPC_GRADE_PREVIEW ? in->grade[k] : in->grade[0];
        p[SPEEDMPC_P_WIND + k] = in->headwind[k];
        p[SPEEDMPC_P_SCHEDULE + k] = schedule;
    }
    for (int k = 0; k <= N; ++k) {
        const double given = in->speed_limit ? in->speed_limit[k] : INFINITY;
        double value = in->speed_ref[k];
        if (SPEEDMPC_SPEED_LIMIT && SPEEDMPC_SHAPE_REFERENCE && !(given >= value)) value = given; /* numpy.minimum */
        ref[k] = value;
        limit[k] = (given < SPEEDMPC_NO_LIMIT || isnan(given)) ? given : SPEEDMPC_NO_LIMIT;
    }
    /* the lead: its speed extrapolated with its acceleration decaying over SPEEDMPC_LEAD_ACCEL_DECAY, and
     * the shortfall of the desired gap allowed to close linearly over SPEEDMPC_GAP_RECOVERY_TIME */
    const int lead = SPEEDMPC_FOLLOW_LEAD && !(in->lead_gap == INFINITY);
    double *v_lead = p + SPEEDMPC_P_V_LEAD, *allowance = p + SPEEDMPC_P_GAP_ALLOWANCE;
    p[SPEEDMPC_P_GAP0] = lead ? in->lead_gap : SPEEDMPC_NO_LEAD_GAP;
    const double desired = SPEEDMPC_STANDSTILL_GAP + SPEEDMPC_TIME_GAP * in->speed;
    const double shortfall = lead && desired > in->lead_gap ? desired - in->lead_gap : 0.0;
    /* at rest the prediction creeps by millimetres: a few centimetres more are allowed */
    const double at_rest = lead && in->speed < SPEEDMPC_LAUNCH_SPEED ? SPEEDMPC_STANDSTILL_GAP_TOLERANCE : 0.0;
    double accel = lead ? in->lead_accel : 0.0;
    const double decay = exp(-SPEEDMPC_SAMPLE_TIME / SPEEDMPC_LEAD_ACCEL_DECAY);
    v_lead[0] = lead ? in->lead_speed : in->speed;
    double travelled = 0.0;
    for (int k = 0; k <= N; ++k) {
        if (k > 0) {
            const double next = v_lead[k - 1] + SPEEDMPC_SAMPLE_TIME * accel;
            v_lead[k] = next > 0.0 || isnan(next) ? next : 0.0;
            accel *= decay;
        }
        /* the shortfall closes linearly over the recovery time, but no faster than the lead's travel could
         * open it (a stopped ego behind a stopped lead cannot open the gap at all) */
        if (k > 0) travelled += 0.5 * SPEEDMPC_SAMPLE_TIME * (v_lead[k - 1] + v_lead[k]);
        const double left = 1.0 - k * SPEEDMPC_SAMPLE_TIME / SPEEDMPC_GAP_RECOVERY_TIME;
        const double linear = left > 0.0 ? shortfall * left : 0.0, by_lead = shortfall - travelled;
        allowance[k] = (linear > by_lead ? linear : by_lead > 0.0 ? by_lead : 0.0) + at_rest;
        /* behind a lead the reference is at most its speed plus the gap's surplus closed over the recovery
         * time (minus a shortfall opened over it): the set speed an upper target, the gap rows a backstop */
        const double cap = v_lead[k] + (in->lead_gap - desired) / SPEEDMPC_GAP_RECOVERY_TIME;
        if (lead && !(ref[k] <= (cap > 0.0 ? cap : 0.0))) ref[k] = cap > 0.0 ? cap : 0.0;
    }
    if (SPEEDMPC_SHAPE_REFERENCE) shape_reference(in->speed, ref);
    p[SPEEDMPC_P_ACCEL_HOLD] = 0.0;
    if (SPEEDMPC_FOLLOW_LEAD) { /* the first interval's acceleration under the effort applied last */
        const double x0[2] = {in->speed, in->load}, effort = p[SPEEDMPC_P_EFFORT_PREV];
        const double d[3] = {p[SPEEDMPC_P_GRADE], p[SPEEDMPC_P_WIND], p[SPEEDMPC_P_PAYLOAD]};
        const double schedule_0[2] = {p[SPEEDMPC_P_SCHEDULE], p[SPEEDMPC_P_GEAR]};
        const double *arg[SPEEDMPC_SZ_ARG];
        double *res[SPEEDMPC_SZ_RES], xf[2] = {NAN, NAN}, work[SPEEDMPC_SZ_W + 1];
        long long int iw[SPEEDMPC_SZ_IW + 1];
        arg[0] = x0;
        arg[1] = &effort;
        arg[2] = d;
        arg[3] = schedule_0;
        res[0] = xf;
        if (speedmpc_stage_value(arg, res, iw, work, 0)) xf[0] = NAN;
        p[SPEEDMPC_P_ACCEL_HOLD] = (xf[0] - in->speed) / SPEEDMPC_SAMPLE_TIME;
    }
}

/* The stage map (with its Jacobians if A is not NULL). */
static int stage(speedmpc_workspace *ws, const double *p, int k, const double *x, double e, double *xf, double *A,
                 double *B) {
    const double d[3] = {p[SPEEDMPC_P_GRADE + k], p[SPEEDMPC_P_WIND + k], p[SPEEDMPC_P_PAYLOAD]};
    const double schedule[2] = {p[SPEEDMPC_P_SCHEDULE + k], p[SPEEDMPC_P_GEAR]};
    ws->arg[0] = x;
    ws->arg[1] = &e;
    ws->arg[2] = d;
    ws->arg[3] = schedule;
    ws->res[0] = xf;
    if (!A) return speedmpc_stage_value(ws->arg, ws->res, ws->iw, ws->work, 0);
    ws->res[1] = A;
    ws->res[2] = B;
    return speedmpc_stage(ws->arg, ws->res, ws->iw, ws->work, 0);
}

/* Value of y = [v, e, p] at index col. */
static double y_value(const double *x, const double *e, const double *p, int col) {
    return col < NY_V ? x[2 * col] : (col < NY_E ? e[col - NY_V] : p[col - NY_E]);
}

/* Values of a linear map in y (compressed rows) at x, e, p. */
static void linear_map(const int *start, const int *column, const double *value, const double *offset, int rows,
                       const double *x, const double *e, const double *p, double *out) {
    for (int i = 0; i < rows; ++i) {
        double sum = offset[i];
        for (int k = start[i]; k < start[i + 1]; ++k) sum += value[k] * y_value(x, e, p, column[k]);
        out[i] = sum;
    }
}

/* Jacobians of a linear map in y with respect to the efforts (row-major, rows x N) and x0 (rows x 2). */
static void linear_map_jacobian(const speedmpc_workspace *ws, const int *start, const int *column, const double *value,
                                int rows, double *jac, double *jac_x0) {
    memset(jac, 0, sizeof(double) * (size_t)rows * N);
    memset(jac_x0, 0, sizeof(double) * (size_t)rows * 2);
    for (int i = 0; i < rows; ++i) {
        double *row = jac + (size_t)i * N;
        for (int k = start[i]; k < start[i + 1]; ++k) {
            const int col = column[k];
            const double a = value[k];
            if (col < NY_V) {
                const double *s = ws->sens + (size_t)(2 * col) * N; /* d v_col / d e */
                for (int j = 0; j < col; ++j) row[j] += a * s[j];
                jac_x0[2 * i] += a * ws->sens_x0[4 * col];
                jac_x0[2 * i + 1] += a * ws->sens_x0[4 * col + 1];
            } else if (col < NY_E) {
                row[col - NY_V] += a;
            } else if (col - NY_E == SPEEDMPC_P_X0 || col - NY_E == SPEEDMPC_P_X0 + 1) {
                jac_x0[2 * i + (col - NY_E - SPEEDMPC_P_X0)] += a;
            }
        }
    }
}

static double penalty(const double *c) {
    double value = 0.0;
    for (int i = 0; i < SPEEDMPC_N_C; ++i)
        if (c[i] > 0.0) value += speedmpc_rho1[i] * c[i] + speedmpc_rho2[i] * c[i] * c[i];
    return value;
}

/* Merit of efforts e at the parameters; the speeds are left in ws->x. Returns 0, or 1 on a failed rollout. */
static int merit(speedmpc_workspace *ws, const double *p, const double *e, double *value) {
    ws->x[0] = p[SPEEDMPC_P_X0];
    ws->x[1] = p[SPEEDMPC_P_X0 + 1];
    for (int k = 0; k < N; ++k)
        if (stage(ws, p, k, ws->x + 2 * k, e[k], ws->x + 2 * (k + 1), NULL, NULL)) return 1;
    double r[SPEEDMPC_N_R];
    linear_map(speedmpc_r_row_start, speedmpc_r_column, speedmpc_r_value, speedmpc_r_offset, SPEEDMPC_N_R, ws->x, e,
               p, r);
    linear_map(speedmpc_c_row_start, speedmpc_c_column, speedmpc_c_value, speedmpc_c_offset, SPEEDMPC_N_C, ws->x, e,
               p, ws->qp_ws.scratch);
    double sum = 0.0;
    for (int i = 0; i < SPEEDMPC_N_R; ++i) sum += r[i] * r[i];
    *value = sum + penalty(ws->qp_ws.scratch);
    return !isfinite(*value);
}

int speedmpc_evaluate(speedmpc_workspace *ws, const double *p, const double *e, double *value, double *speeds) {
    const int failed = merit(ws, p, e, value);
    for (int k = 0; k <= N; ++k) speeds[k] = ws->x[2 * k];
    return failed;
}

/* Rollout with sensitivities at ws->e, then the QP of the step (H, g, rows, bounds). */
static int linearise(speedmpc_workspace *ws) {
    const double *p = ws->p;
    double A[4], B[2];
    ws->x[0] = p[SPEEDMPC_P_X0];
    ws->x[1] = p[SPEEDMPC_P_X0 + 1];
    memset(ws->sens, 0, sizeof ws->sens);
    memset(ws->sens_x0, 0, sizeof ws->sens_x0);
    ws->sens_x0[0] = ws->sens_x0[3] = 1.0;
    for (int k = 0; k < N; ++k) {
        if (stage(ws, p, k, ws->x + 2 * k, ws->e[k], ws->x + 2 * (k + 1), A, B)) return 1;
        /* A is column-major: x_{k+1} = A x_k + B e_k to first order */
        const double *s0 = ws->sens + (size_t)(2 * k) * N, *s1 = s0 + N;
        double *t0 = ws->sens + (size_t)(2 * k + 2) * N, *t1 = t0 + N;
        for (int j = 0; j < k; ++j) {
            t0[j] = A[0] * s0[j] + A[2] * s1[j];
            t1[j] = A[1] * s0[j] + A[3] * s1[j];
        }
        t0[k] = B[0];
        t1[k] = B[1];
        const double *z = ws->sens_x0 + 4 * k;
        double *w = ws->sens_x0 + 4 * (k + 1);
        w[0] = A[0] * z[0] + A[2] * z[2];
        w[1] = A[0] * z[1] + A[2] * z[3];
        w[2] = A[1] * z[0] + A[3] * z[2];
        w[3] = A[1] * z[1] + A[3] * z[3];
    }
    if (!all_finite(ws->x, 2 * (N + 1))) return 1;
    linear_map(speedmpc_r_row_start, speedmpc_r_column, speedmpc_r_value, speedmpc_r_offset, SPEEDMPC_N_R, ws->x,
               ws->e, p, ws->r);
    linear_map(speedmpc_c_row_start, speedmpc_c_column, speedmpc_c_value, speedmpc_c_offset, SPEEDMPC_N_C, ws->x,
               ws->e, p, ws->qp.c);
    linear_map_jacobian(ws, speedmpc_r_row_start, speedmpc_r_column, speedmpc_r_value, SPEEDMPC_N_R, ws->jr,
                        ws->jr_x0);
    linear_map_jacobian(ws, speedmpc_c_row_start, speedmpc_c_column, speedmpc_c_value, SPEEDMPC_N_C, ws->qp.A,
                        ws->jc_x0);
    /* Gauss-Newton: H = 2 J'J + reg I, g = 2 J'r */
    double *H = ws->qp.H;
    memset(H, 0, sizeof ws->qp.H);
    memset(ws->qp.g, 0, sizeof ws->qp.g);
    double sum = 0.0;
    for (int i = 0; i < SPEEDMPC_N_R; ++i) {
        const double *row = ws->jr + (size_t)i * N;
        const double ri = ws->r[i];
        sum += ri * ri;
        for (int a = row_first_r[i]; a < row_length_r[i]; ++a) {
            const double scaled = 2.0 * row[a];
            ws->qp.g[a] += scaled * ri;
            for (int b = row_first_r[i]; b <= a; ++b) H[(size_t)a * N + b] += scaled * row[b];
        }
    }
    for (int a = 0; a < N; ++a) {
        H[(size_t)a * N + a] += SPEEDMPC_HESSIAN_REGULARISATION;
        for (int b = 0; b < a; ++b) H[(size_t)b * N + a] = H[(size_t)a * N + b];
        ws->qp.lb[a] = -1.0 - ws->e[a];
        ws->qp.ub[a] = 1.0 - ws->e[a];
    }
    ws->merit = sum + penalty(ws->qp.c);
    return !isfinite(ws->merit);
}

/* The QP of the linearisation; returns 0 or the step's failure status. */
static int solve_qp(speedmpc_workspace *ws, speedmpc_output *out) {
    const double deadline = SPEEDMPC_DEADLINE > 0.0 ? ws->start_time + SPEEDMPC_DEADLINE : 0.0;
    const int status = speedmpc_qp_solve(&ws->qp_ws, &ws->qp, SPEEDMPC_QP_MAX_ITER, SPEEDMPC_QP_TOLERANCE, deadline);
    out->qp_iterations += ws->qp_ws.iterations;
    if (status == SPEEDMPC_QP_SOLVED) return 0;
    if (status == SPEEDMPC_QP_DEADLINE) return SPEEDMPC_DEADLINE_REACHED;
    if (status == SPEEDMPC_QP_NOT_FINITE) return SPEEDMPC_NON_FINITE_ITERATE;
    return SPEEDMPC_QP_FAILED;
}

static double step_norm(const double *d) {
    double norm = 0.0;
    for (int j = 0; j < N; ++j) norm = fmax(norm, fabs(d[j]));
    return norm;
}

/* Backtracking on the merit along the QP step d from ws->e (its merit ws->merit); updates ws->e. */
static int line_search(speedmpc_workspace *ws, speedmpc_output *out) {
    const double *d = ws->qp_ws.iterate.d;
    double r_squared = 0.0;
    for (int i = 0; i < SPEEDMPC_N_R; ++i) r_squared += ws->r[i] * ws->r[i];
    const double predicted = ws->merit - (r_squared + ws->qp_ws.objective);
    double alpha = 1.0, value = ws->merit;
    int accepted = 0;
    /* the QP predicts a decrease below the square of the step tolerance: stationary */
    ws->stationary = predicted <= SPEEDMPC_TOLERANCE * SPEEDMPC_TOLERANCE * (1.0 + ws->merit);
    for (int trial = 0; trial <= SPEEDMPC_LINE_SEARCH_ITERATIONS; ++trial) {
        for (int j = 0; j < N; ++j) ws->trial[j] = ws->e[j] + alpha * d[j];
        if (merit(ws, ws->p, ws->trial, &value)) return SPEEDMPC_NON_FINITE_ITERATE;
        if (value <= ws->merit - 1e-4 * alpha * (predicted > 0.0 ? predicted : 0.0)) {
            accepted = 1;
            break;
        }
        if (trial < SPEEDMPC_LINE_SEARCH_ITERATIONS) alpha *= 0.5;
    }
    if (!accepted) out->line_search_failures += 1; /* the shortest step is taken */
    memcpy(ws->e, ws->trial, sizeof ws->e);
    out->step_norm = alpha * step_norm(d);
    out->merit = value;
    return 0;
}

/* The parameters of a step at state x0, and its effort guess. */
static void start(speedmpc_workspace *ws, const speedmpc_input *in, const double x0[2]) {
    speedmpc_input at = *in;
    at.speed = x0[0];
    at.load = x0[1];
    speedmpc_parameters(&at, ws->p);
    double highest = ws->p[SPEEDMPC_P_V_REF];
    for (int k = 1; k <= N; ++k)
        if (ws->p[SPEEDMPC_P_V_REF + k] > highest) highest = ws->p[SPEEDMPC_P_V_REF + k];
    /* at rest the prediction has no throttle gradient at zero effort: start from a launch effort */
    const int launch = x0[0] < SPEEDMPC_LAUNCH_SPEED && highest > SPEEDMPC_LAUNCH_SPEED;
    for (int k = 0; k < N; ++k) {
        if (launch) ws->e[k] = SPEEDMPC_LAUNCH_EFFORT;
        else if (ws->has_plan) ws->e[k] = ws->plan[k + 1 < N ? k + 1 : N - 1];
        else ws->e[k] = ws->p[SPEEDMPC_P_EFFORT_PREV];
    }
}

static int valid(const speedmpc_input *in) {
    return in && in->speed_ref && in->grade && in->headwind && in->gear >= 1 && in->gear <= SPEEDMPC_N_GEARS;
}

static void clear(speedmpc_output *out) {
    memset(out, 0, sizeof *out);
    out->step_norm = out->merit = NAN;
    out->source = SPEEDMPC_NO_COMMAND;
}

/* Apply the iterate as the new plan. */
static int accept(speedmpc_workspace *ws, speedmpc_output *out, int status) {
    for (int k = 0; k < N; ++k) /* the QP keeps the box up to rounding */
        ws->plan[k] = ws->e[k] < -1.0 ? -1.0 : (ws->e[k] > 1.0 ? 1.0 : ws->e[k]);
    ws->has_plan = 1;
    ws->plan_age = 0;
    const double e0 = ws->plan[0];
    out->throttle = e0 > 0.0 ? e0 : 0.0;
    out->brake = e0 < 0.0 ? -e0 : 0.0;
    out->source = SPEEDMPC_FROM_PLAN;
    return out->status = status;
}

/* Failed: the previous plan shifted by the samples since it was made, while it lasts. */
static int fall_back(speedmpc_workspace *ws, speedmpc_output *out, int status) {
    ws->plan_age += 1;
    ws->has_prediction = 0;
    ws->prepared = 0;
    out->throttle = out->brake = 0.0;
    if (ws->has_plan && ws->plan_age < N) {
        const double e = ws->plan[ws->plan_age];
        out->throttle = e > 0.0 ? e : 0.0;
        out->brake = e < 0.0 ? -e : 0.0;
        out->source = SPEEDMPC_FROM_SHIFTED_PLAN;
    } else {
        ws->has_plan = 0;
        out->source = SPEEDMPC_NO_COMMAND;
    }
    if (status == SPEEDMPC_DEADLINE_REACHED) out->deadline_missed = 1;
    return out->status = status;
}

/* The state predicted for the next sample: the measured state advanced under the applied effort. */
static void predict(speedmpc_workspace *ws, const double x0[2], double effort) {
    ws->has_prediction = !stage(ws, ws->p, 0, x0, effort, ws->prediction, NULL, NULL) &&
                         all_finite(ws->prediction, 2);
}

static int sqp(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out) {
    const double x0[2] = {in->speed, in->load};
    start(ws, in, x0);
    if (!all_finite(ws->p, SPEEDMPC_N_P)) return fall_back(ws, out, SPEEDMPC_INVALID_INPUT);
    for (;;) {
        if (linearise(ws)) return fall_back(ws, out, SPEEDMPC_NON_FINITE_ITERATE);
        const int failed = solve_qp(ws, out);
        if (failed == SPEEDMPC_DEADLINE_REACHED && out->iterations > 0) {
            out->deadline_missed = 1;
            return accept(ws, out, SPEEDMPC_DEADLINE_REACHED);
        }
        if (failed) return fall_back(ws, out, failed);
        out->iterations += 1;
        const int error = line_search(ws, out);
        if (error) return fall_back(ws, out, error);
        if (out->step_norm <= SPEEDMPC_TOLERANCE || ws->stationary) return accept(ws, out, SPEEDMPC_SOLVE_SUCCEEDED);
        /* capped: the last iterate is inside the box and no worse than the warm start; it is
         * applied with the cap's status, which the caller counts */
        if (out->iterations == SPEEDMPC_MAX_ITER) return accept(ws, out, SPEEDMPC_MAXIMUM_ITERATIONS_EXCEEDED);
        if (SPEEDMPC_DEADLINE > 0.0 && speedmpc_qp_clock() > ws->start_time + SPEEDMPC_DEADLINE) {
            out->deadline_missed = 1;
            return accept(ws, out, SPEEDMPC_DEADLINE_REACHED);
        }
    }
}

int speedmpc_prepare(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out) {
    const double began = speedmpc_qp_clock();
    clear(out);
    ws->start_time = began;
    ws->prepared = 0;
    if (!ws->initialised) return out->status = SPEEDMPC_NOT_INITIALISED;
    if (!valid(in)) return out->status = SPEEDMPC_INVALID_INPUT;
    const double measured[2] = {in->speed, in->load};
    const int predicted = ws->has_prediction && ws->has_plan;
    const double *x0 = predicted ? ws->prediction : measured;
    start(ws, in, x0);
    ws->prepared_x0[0] = x0[0];
    ws->prepared_x0[1] = x0[1];
    int status = 0;
    if (!all_finite(ws->p, SPEEDMPC_N_P)) status = SPEEDMPC_INVALID_INPUT;
    /* each iteration: linearise, QP, line search; the last QP's factorization serves the feedback */
    for (int it = 0; !status && it < SPEEDMPC_RTI_ITERATIONS; ++it) {
        if (linearise(ws)) status = SPEEDMPC_NON_FINITE_ITERATE;
        else status = solve_qp(ws, out);
        if (!status) {
            out->iterations += 1;
            status = line_search(ws, out);
        }
    }
    out->prepare_time = speedmpc_qp_clock() - began;
    ws->prepared = !status;
    return out->status = status ? status : SPEEDMPC_ITERATION_DONE;
}

int speedmpc_feedback(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out) {
    const double began = speedmpc_qp_clock();
    if (!ws->prepared) return fall_back(ws, out, SPEEDMPC_NOT_INITIALISED);
    ws->prepared = 0;
    const double measured[2] = {in->speed, in->load};
    const double dx[2] = {measured[0] - ws->prepared_x0[0], measured[1] - ws->prepared_x0[1]};
    if (!(isfinite(dx[0]) && isfinite(dx[1]))) return fall_back(ws, out, SPEEDMPC_INVALID_INPUT);
    if (dx[0] != 0.0 || dx[1] != 0.0) {
        /* the residuals and rows move by J_x0 dx: g by 2 J' J_x0 dx, c by C_x0 dx */
        double moved[SPEEDMPC_N_R];
        for (int i = 0; i < SPEEDMPC_N_R; ++i) moved[i] = ws->jr_x0[2 * i] * dx[0] + ws->jr_x0[2 * i + 1] * dx[1];
        memset(ws->dg, 0, sizeof ws->dg);
        for (int i = 0; i < SPEEDMPC_N_R; ++i) {
            const double *row = ws->jr + (size_t)i * N;
            for (int a = row_first_r[i]; a < row_length_r[i]; ++a) ws->dg[a] += 2.0 * row[a] * moved[i];
        }
        for (int i = 0; i < SPEEDMPC_N_C; ++i) ws->dc[i] = ws->jc_x0[2 * i] * dx[0] + ws->jc_x0[2 * i + 1] * dx[1];
        /* the prepared plan moves by the QP solution's first-order change for the measured state */
        speedmpc_qp_sensitivity(&ws->qp_ws, &ws->qp, ws->dg, ws->dc, ws->dd);
        for (int j = 0; j < N; ++j) {
            double value = ws->e[j] + ws->dd[j];
            ws->e[j] = value < -1.0 ? -1.0 : (value > 1.0 ? 1.0 : value);
        }
    }
    if (!all_finite(ws->e, N)) return fall_back(ws, out, SPEEDMPC_NON_FINITE_ITERATE);
    accept(ws, out, SPEEDMPC_ITERATION_DONE);
    out->feedback_time = speedmpc_qp_clock() - began;
    if (SPEEDMPC_DEADLINE > 0.0 && speedmpc_qp_clock() > ws->start_time + SPEEDMPC_DEADLINE) {
        out->deadline_missed = 1;
        out->status = SPEEDMPC_DEADLINE_REACHED;
    }
    ws->p[SPEEDMPC_P_X0] = measured[0];
    ws->p[SPEEDMPC_P_X0 + 1] = measured[1];
    predict(ws, measured, ws->plan[0]);
    return out->status;
}

int speedmpc_step(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out) {
    clear(out);
    ws->start_time = speedmpc_qp_clock();
    if (!ws->initialised) return out->status = SPEEDMPC_NOT_INITIALISED;
    if (!valid(in)) return fall_back(ws, out, SPEEDMPC_INVALID_INPUT);
    if (!SPEEDMPC_RTI) {
        const int status = sqp(ws, in, out);
        out->feedback_time = speedmpc_qp_clock() - ws->start_time;
        return status;
    }
    const int prepared = speedmpc_prepare(ws, in, out);
    if (prepared != SPEEDMPC_ITERATION_DONE) return fall_back(ws, out, prepared);
    return speedmpc_feedback(ws, in, out);
}
