/*
 * speedmpc: the exported speed-tracking MPC (Gauss-Newton SQP, multiple shooting).
 *
 * One controller step solves the optimal control problem of the exporting scenario from the
 * measured state and the preview over the horizon, with a warm start from the previous plan.
 * All memory is the caller's speedmpc_workspace (fixed size, no allocation in any call); the
 * number of SQP iterations per step is capped at SPEEDMPC_ITERATION_CAP, each QP at the QP
 * iteration cap of the export, so a step always returns.
 *
 * Units: SI (m/s, m/s^2, rad, kg); throttle and brake in [0, 1].
 */
#ifndef SPEEDMPC_H
#define SPEEDMPC_H

#include "speedmpc_config.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Outcome of the solve (speedmpc_output.status). */
enum speedmpc_status {
    SPEEDMPC_SOLVED = 0,          /* KKT tolerances met */
    SPEEDMPC_CAP_REACHED = 1,    /* SPEEDMPC_ITERATION_CAP reached; accepted in RTI mode if the shooting gaps are closed */
    SPEEDMPC_INVALID_INPUT = 2,   /* a non-finite or out-of-range input; nothing was solved */
    SPEEDMPC_NON_FINITE = 3,      /* the iterate or its KKT residuals became NaN or infinite */
    SPEEDMPC_UNUSABLE = 4,        /* the solver stopped, but the iterate leaves its bounds or gaps */
    SPEEDMPC_SOLVER_ERROR = 5,    /* a generated function reported an error */
    SPEEDMPC_NOT_INITIALISED = 6  /* speedmpc_init was not called or failed */
};

/* Where the returned command comes from (speedmpc_output.source). */
enum speedmpc_source {
    SPEEDMPC_FROM_PLAN = 0,         /* the new solution: status SOLVED (or CAP_REACHED in RTI mode) */
    SPEEDMPC_FROM_SHIFTED_PLAN = 1, /* the solve failed: the previous plan, shifted by the samples since */
    SPEEDMPC_NO_COMMAND = 2         /* no plan left: throttle and brake are 0, apply your own fallback */
};

/* What the controller sees at a sample. */
typedef struct {
    double speed;               /* measured speed [m/s], >= 0 */
    double load;                /* engine load state [-], in [0, 1] */
    double previous_throttle;   /* command applied over the last sample, in [0, 1] */
    double previous_brake;      /* in [0, 1] */
    double payload;             /* extra mass [kg], >= 0 */
    int gear;                   /* engaged gear, 1 .. SPEEDMPC_N_GEARS */
    const double *speed_ref;    /* reference speed at t + k Ts, k = 0..N: SPEEDMPC_HORIZON + 1 values [m/s] */
    const double *grade;        /* grade angle over the horizon, k = 0..N-1: SPEEDMPC_HORIZON values [rad] */
    const double *headwind;     /* headwind over the horizon, k = 0..N-1: SPEEDMPC_HORIZON values [m/s] */
    const double *speed_limit;  /* speed limit, k = 0..N, or NULL for none [m/s] (used if SPEEDMPC_SPEED_LIMIT) */
} speedmpc_input;

/* What one step returns. */
typedef struct {
    double throttle;    /* command to apply until the next sample, in [0, 1] */
    double brake;       /* in [0, 1] */
    int status;         /* enum speedmpc_status of this step's solve */
    int source;         /* enum speedmpc_source of the command */
    int iterations;     /* SQP iterations taken, 0 .. SPEEDMPC_ITERATION_CAP */
    double primal_infeasibility;  /* KKT residuals of the returned iterate (NaN if not solved) */
    double dual_infeasibility;
} speedmpc_output;

/* Fixed-size controller memory; treat the members as private. */
typedef struct {
    int initialised;
    int memory_id[4];           /* CasADi memory of the generated functions */
    int has_plan;
    int plan_age;
    double w[SPEEDMPC_N_W];     /* iterate: [v, load] * (N+1), then [throttle, brake] * N */
    double lam_x[SPEEDMPC_N_W];
    double lam_g[SPEEDMPC_N_G];
    double w_next[SPEEDMPC_N_W];
    double lam_x_next[SPEEDMPC_N_W];
    double lam_g_next[SPEEDMPC_N_G];
    double g[SPEEDMPC_N_G];
    double plan_w[SPEEDMPC_N_W];  /* the last accepted solution and its multipliers */
    double plan_lam_x[SPEEDMPC_N_W];
    double plan_lam_g[SPEEDMPC_N_G];
    double params[SPEEDMPC_N_P];
    const double *arg[SPEEDMPC_SZ_ARG];
    double *res[SPEEDMPC_SZ_RES];
    long long int iw[SPEEDMPC_SZ_IW];
    double work[SPEEDMPC_SZ_W];
} speedmpc_workspace;

/* Prepare a workspace; returns 0 on success, nonzero if the generated functions have no free memory. */
int speedmpc_init(speedmpc_workspace *ws);

/* Forget the previous plan (the next step starts cold, from the previous command held). */
void speedmpc_reset(speedmpc_workspace *ws);

/* Release the generated functions' memory held by the workspace. */
void speedmpc_free(speedmpc_workspace *ws);

/* One controller step. Returns out->status. Never loops beyond the iteration caps. */
int speedmpc_step(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out);

/* sizeof(speedmpc_workspace), for callers through a foreign-function interface. */
unsigned long speedmpc_workspace_size(void);

/* Name of a status code, for logs. */
const char *speedmpc_status_name(int status);

#ifdef __cplusplus
}
#endif

#endif
