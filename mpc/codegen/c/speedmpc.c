/*
 * speedmpc controller step: reference shaping, warm start, the capped Gauss-Newton SQP loop
 * (one generated sqpmethod iteration per pass, stopped on the KKT tolerances), acceptance
 * checks and the shifted-plan fallback. Mirrors speedmpc.mpc.controllers.nmpc.controller.MPCController.step of the exporting
 * speedmpc version.
 */
#include "speedmpc.h"
#include "speedmpc_generated.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

enum { N = SPEEDMPC_HORIZON, NX = 2 * (SPEEDMPC_HORIZON + 1), NU = 2 * SPEEDMPC_HORIZON };
enum { MEM_SQP = 0, MEM_KKT = 1, MEM_INTERVAL = 2 };

/* parameter layout: x0 (2), u_prev (2), payload, gear, v_ref (N+1), grade (N), wind (N), v_lim (N+1), schedule (N) */
enum {
    P_REF = 6,
    P_GRADE = P_REF + N + 1,
    P_WIND = P_GRADE + N,
    P_LIMIT = P_WIND + N,
    P_SCHEDULE = P_LIMIT + N + 1
};

int speedmpc_init(speedmpc_workspace *ws) {
    memset(ws, 0, sizeof *ws);
    ws->memory_id[MEM_SQP] = speedmpc_sqp_iteration_checkout();
    ws->memory_id[MEM_KKT] = speedmpc_kkt_checkout();
    ws->memory_id[MEM_INTERVAL] = speedmpc_interval_checkout();
    if (ws->memory_id[MEM_SQP] < 0 || ws->memory_id[MEM_KKT] < 0 || ws->memory_id[MEM_INTERVAL] < 0) {
        speedmpc_free(ws);
        return 1;
    }
    ws->initialised = 1;
    return 0;
}

void speedmpc_reset(speedmpc_workspace *ws) {
    ws->has_plan = 0;
    ws->plan_age = 0;
}

void speedmpc_free(speedmpc_workspace *ws) {
    if (ws->memory_id[MEM_SQP] >= 0) speedmpc_sqp_iteration_release(ws->memory_id[MEM_SQP]);
    if (ws->memory_id[MEM_KKT] >= 0) speedmpc_kkt_release(ws->memory_id[MEM_KKT]);
    if (ws->memory_id[MEM_INTERVAL] >= 0) speedmpc_interval_release(ws->memory_id[MEM_INTERVAL]);
    ws->memory_id[MEM_SQP] = ws->memory_id[MEM_KKT] = ws->memory_id[MEM_INTERVAL] = -1;
    ws->initialised = 0;
}

unsigned long speedmpc_workspace_size(void) { return (unsigned long)sizeof(speedmpc_workspace); }

const char *speedmpc_status_name(int status) {
    switch (status) {
    case SPEEDMPC_SOLVED: return "Solve_Succeeded";
    case SPEEDMPC_CAP_REACHED: return "Maximum_Iterations_Exceeded";
    case SPEEDMPC_INVALID_INPUT: return "invalid_input";
    case SPEEDMPC_NON_FINITE: return "Non_Finite_Iterate";
    case SPEEDMPC_UNUSABLE: return "Unusable_Iterate";
    case SPEEDMPC_SOLVER_ERROR: return "solver_error";
    case SPEEDMPC_NOT_INITIALISED: return "not_initialised";
    default: return "unknown";
    }
}

static double clip01(double value) {
    /* numpy.clip(value, 0, 1) */
    return value < 0.0 ? 0.0 : (value > 1.0 ? 1.0 : value);
}

static int all_finite(const double *values, int n) {
    for (int i = 0; i < n; ++i)
        if (!isfinite(values[i])) return 0;
    return 1;
}

/* Rate-limit the previewed reference: reachable from the speed and braking ahead of drops. */
static void shape_reference(double speed, double *ref, double accel, double decel) {
    const double ts = SPEEDMPC_SAMPLE_TIME;
    if (!(all_finite(ref, N + 1) && isfinite(speed))) return;
    for (int k = N - 1; k >= 0; --k) {
        double later = ref[k + 1] + decel * ts;
        if (later < ref[k]) ref[k] = later;
    }
    ref[0] = speed;
    for (int k = 1; k <= N; ++k) {
        double low = ref[k - 1] - decel * ts, high = ref[k - 1] + accel * ts;
        double value = ref[k] > low ? ref[k] : low;
        ref[k] = value < high ? value : high;
    }
}

static void build_parameters(speedmpc_workspace *ws, const speedmpc_input *in) {
    double *p = ws->params;
    p[0] = in->speed;
    p[1] = in->load;
    p[2] = in->previous_throttle;
    p[3] = in->previous_brake;
    p[4] = in->payload;
    p[5] = (double)in->gear;
    for (int k = 0; k < N; ++k) {
        p[P_GRADE + k] = SPEEDMPC_GRADE_PREVIEW ? in->grade[k] : in->grade[0];
        p[P_WIND + k] = in->headwind[k];
    }
    for (int k = 0; k <= N; ++k) {
        double limit = in->speed_limit ? in->speed_limit[k] : INFINITY;
        double ref = in->speed_ref[k];
        if (SPEEDMPC_SPEED_LIMIT && SPEEDMPC_SHAPE_REFERENCE && limit < ref) ref = limit; /* numpy.minimum */
        if (SPEEDMPC_SPEED_LIMIT && SPEEDMPC_SHAPE_REFERENCE && isnan(limit)) ref = limit;
        p[P_REF + k] = ref;
        p[P_LIMIT + k] = (limit < 1e3 || isnan(limit)) ? limit : 1e3;
    }
    if (SPEEDMPC_SHAPE_REFERENCE)
        shape_reference(in->speed, p + P_REF, SPEEDMPC_SHAPING_ACCEL, SPEEDMPC_SHAPING_DECEL);
    for (int k = 0; k < N; ++k) {
        /* the throttle the shift speeds are taken at: the previous plan's, shifted by one sample */
        if (ws->has_plan)
            p[P_SCHEDULE + k] = ws->plan_w[NX + 2 * (k + 1 < N ? k + 1 : N - 1)];
        else
            p[P_SCHEDULE + k] = in->previous_throttle;
    }
}

/* Warm start: the last accepted solution shifted by one sample, its multipliers as they are. */
static void warm_start(speedmpc_workspace *ws) {
    memcpy(ws->w, ws->plan_w + 2, (size_t)(NX - 2) * sizeof(double));
    memcpy(ws->w + NX, ws->plan_w + NX + 2, (size_t)(NU - 2) * sizeof(double));
    ws->w[NX - 2] = ws->plan_w[NX - 2];
    ws->w[NX - 1] = ws->plan_w[NX - 1];
    ws->w[NX + NU - 2] = ws->plan_w[NX + NU - 2];
    ws->w[NX + NU - 1] = ws->plan_w[NX + NU - 1];
    ws->w[0] = ws->params[0];
    ws->w[1] = ws->params[1];
    memcpy(ws->lam_x, ws->plan_lam_x, sizeof ws->lam_x);
    memcpy(ws->lam_g, ws->plan_lam_g, sizeof ws->lam_g);
}

/* Cold start: an input held (the previous command, or the launch guess) and the states rolled out. */
static int cold_start(speedmpc_workspace *ws, const double u0[2]) {
    const double *p = ws->params;
    double d[3], schedule[2], fuel;
    ws->w[0] = p[0];
    ws->w[1] = p[1];
    for (int k = 0; k < N; ++k) {
        d[0] = p[P_GRADE + k];
        d[1] = p[P_WIND + k];
        d[2] = p[4];
        schedule[0] = p[P_SCHEDULE + k];
        schedule[1] = p[5];
        ws->arg[0] = ws->w + 2 * k;
        ws->arg[1] = u0;
        ws->arg[2] = d;
        ws->arg[3] = schedule;
        ws->res[0] = ws->w + 2 * (k + 1);
        ws->res[1] = &fuel;
        if (speedmpc_interval(ws->arg, ws->res, ws->iw, ws->work, ws->memory_id[MEM_INTERVAL])) return 1;
    }
    for (int k = 0; k < N; ++k) {
        ws->w[NX + 2 * k] = u0[0];
        ws->w[NX + 2 * k + 1] = u0[1];
    }
    memset(ws->lam_x, 0, sizeof ws->lam_x);
    memset(ws->lam_g, 0, sizeof ws->lam_g);
    return 0;
}

/* Primal and dual infeasibility of the iterate; both NaN if anything in it is not finite. */
static int kkt(speedmpc_workspace *ws, double *primal, double *dual) {
    double total;
    ws->arg[0] = ws->w;
    ws->arg[1] = ws->params;
    ws->arg[2] = ws->lam_x;
    ws->arg[3] = ws->lam_g;
    ws->res[0] = primal;
    ws->res[1] = dual;
    ws->res[2] = &total; /* fmax and the infinity norm skip NaN; the sum does not */
    if (speedmpc_kkt(ws->arg, ws->res, ws->iw, ws->work, ws->memory_id[MEM_KKT])) return 1;
    if (!isfinite(total)) *primal = *dual = NAN;
    return 0;
}

static int sqp_iteration(speedmpc_workspace *ws) {
    double objective;
    ws->arg[0] = ws->w;
    ws->arg[1] = ws->params;
    ws->arg[2] = speedmpc_lbw;
    ws->arg[3] = speedmpc_ubw;
    ws->arg[4] = speedmpc_lbg;
    ws->arg[5] = speedmpc_ubg;
    ws->arg[6] = ws->lam_x;
    ws->arg[7] = ws->lam_g;
    ws->res[0] = ws->w_next;
    ws->res[1] = &objective;
    ws->res[2] = ws->g;
    ws->res[3] = ws->lam_x_next;
    ws->res[4] = ws->lam_g_next;
    ws->res[5] = NULL;
    if (speedmpc_sqp_iteration(ws->arg, ws->res, ws->iw, ws->work, ws->memory_id[MEM_SQP])) return 1;
    memcpy(ws->w, ws->w_next, sizeof ws->w);
    memcpy(ws->lam_x, ws->lam_x_next, sizeof ws->lam_x);
    memcpy(ws->lam_g, ws->lam_g_next, sizeof ws->lam_g);
    return 0;
}

/* The capped SQP loop; returns the status and sets *accepted as MPC's solve does. */
static int solve(speedmpc_workspace *ws, speedmpc_output *out, int *accepted) {
    double primal = NAN, dual = NAN;
    out->iterations = 0;
    for (;;) {
        /* at least one iteration: a warm start is never already optimal for new measurements */
        if (sqp_iteration(ws)) return SPEEDMPC_SOLVER_ERROR;
        out->iterations += 1;
        if (kkt(ws, &primal, &dual)) return SPEEDMPC_SOLVER_ERROR;
        out->primal_infeasibility = primal;
        out->dual_infeasibility = dual;
        if (!(isfinite(primal) && isfinite(dual))) {
            *accepted = 0;
            return SPEEDMPC_NON_FINITE;
        }
        if (primal < SPEEDMPC_TOL_PRIMAL && dual < SPEEDMPC_TOL_DUAL) {
            *accepted = 1;
            return SPEEDMPC_SOLVED;
        }
        if (out->iterations == SPEEDMPC_ITERATION_CAP) {
            *accepted = SPEEDMPC_RTI;
            return SPEEDMPC_CAP_REACHED;
        }
    }
}

static int usable(const speedmpc_workspace *ws, double primal) {
    for (int i = 0; i < SPEEDMPC_N_W; ++i) {
        double value = ws->w[i];
        if (!isfinite(value)) return 0;
        if (!(value >= speedmpc_lbw[i] - SPEEDMPC_BOUND_TOLERANCE && value <= speedmpc_ubw[i] + SPEEDMPC_BOUND_TOLERANCE))
            return 0;
    }
    return !SPEEDMPC_RTI || primal <= SPEEDMPC_RTI_GAP_TOLERANCE;
}

int speedmpc_step(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out) {
    int status, accepted = 0;
    out->throttle = out->brake = 0.0;
    out->iterations = 0;
    out->primal_infeasibility = out->dual_infeasibility = NAN;
    out->source = SPEEDMPC_NO_COMMAND;
    if (!ws->initialised) return out->status = SPEEDMPC_NOT_INITIALISED;
    if (!in || !in->speed_ref || !in->grade || !in->headwind) return out->status = SPEEDMPC_INVALID_INPUT;
    build_parameters(ws, in);
    if (!all_finite(ws->params, SPEEDMPC_N_P)) {
        status = SPEEDMPC_INVALID_INPUT;
    } else {
        const double launch[2] = {SPEEDMPC_LAUNCH_THROTTLE, 0.0};
        double highest = ws->params[P_REF];
        int error = 0;
        for (int k = 1; k <= N; ++k)
            if (ws->params[P_REF + k] > highest) highest = ws->params[P_REF + k];
        /* at rest the prediction has no throttle gradient at zero throttle: start from a launch guess */
        if (ws->params[0] < SPEEDMPC_LAUNCH_SPEED && highest > SPEEDMPC_LAUNCH_SPEED)
            error = cold_start(ws, launch);
        else if (ws->has_plan)
            warm_start(ws);
        else
            error = cold_start(ws, ws->params + 2);
        if (error) return out->status = SPEEDMPC_SOLVER_ERROR;
        status = solve(ws, out, &accepted);
        if (status != SPEEDMPC_SOLVER_ERROR && accepted && !usable(ws, out->primal_infeasibility))
            status = SPEEDMPC_UNUSABLE;
        else if (status != SPEEDMPC_SOLVER_ERROR && accepted) {
            memcpy(ws->plan_w, ws->w, sizeof ws->w);
            memcpy(ws->plan_lam_x, ws->lam_x, sizeof ws->lam_x);
            memcpy(ws->plan_lam_g, ws->lam_g, sizeof ws->lam_g);
            ws->has_plan = 1;
            ws->plan_age = 0;
            out->throttle = clip01(ws->plan_w[NX]);
            out->brake = clip01(ws->plan_w[NX + 1]);
            out->source = SPEEDMPC_FROM_PLAN;
            return out->status = status;
        }
    }
    /* failed: the previous plan shifted by the samples since it was made, while it lasts */
    ws->plan_age += 1;
    if (ws->has_plan && ws->plan_age < N) {
        out->throttle = clip01(ws->plan_w[NX + 2 * ws->plan_age]);
        out->brake = clip01(ws->plan_w[NX + 2 * ws->plan_age + 1]);
        out->source = SPEEDMPC_FROM_SHIFTED_PLAN;
    } else {
        ws->has_plan = 0;
    }
    return out->status = status;
}
