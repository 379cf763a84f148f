/*
 * speedmpc: the speed-tracking MPC step (Gauss-Newton SQP or real-time iteration).
 *
 * One step solves the optimal control problem of speedmpc_problem.h from the measured state and
 * the preview over the horizon, warm-started from the previous plan: the rollout and its
 * sensitivities from the generated stage function (one linearisation per iteration), the
 * condensed Gauss-Newton QP with the soft constraints' slacks (speedmpc_qp), a backtracking line
 * search on the exact-penalty merit function, and the convergence test on the step.
 *
 * In the real-time mode (SPEEDMPC_RTI) the step is split: speedmpc_prepare linearises and solves
 * the QP at the state predicted for the sample, before the measurement arrives;
 * speedmpc_feedback adds the QP solution's first-order change for the measured state.
 * All memory is the caller's speedmpc_workspace (fixed size, no allocation in any call).
 *
 * Units: SI (m/s, m/s^2, rad, kg); throttle and brake in [0, 1], never both positive.
 */
#ifndef SPEEDMPC_H
#define SPEEDMPC_H

#include "speedmpc_problem.h"
#include "speedmpc_qp.h"

#ifdef __cplusplus
extern "C" {
#endif

/* enum speedmpc_status, enum speedmpc_source, speedmpc_input and speedmpc_output are declared
 * in the generated speedmpc_problem.h. */

/* Fixed-size controller memory; treat the members as private. */
typedef struct {
    int initialised, has_plan, plan_age, prepared, has_prediction, stationary;
    double plan[SPEEDMPC_HORIZON];       /* efforts of the last accepted plan */
    double prediction[2];                /* state predicted for the next sample from the applied command */
    double e[SPEEDMPC_HORIZON];          /* the iterate */
    double trial[SPEEDMPC_HORIZON];
    double p[SPEEDMPC_N_P];
    double x[2 * (SPEEDMPC_HORIZON + 1)];
    double sens[2 * (SPEEDMPC_HORIZON + 1) * SPEEDMPC_HORIZON]; /* d x_k / d e_j, k-major */
    double sens_x0[2 * (SPEEDMPC_HORIZON + 1) * 2];             /* d x_k / d x_0 */
    double r[SPEEDMPC_N_R], jr[SPEEDMPC_N_R * SPEEDMPC_HORIZON], jr_x0[SPEEDMPC_N_R * 2];
    double jc_x0[SPEEDMPC_N_C * 2];
    double merit;
    speedmpc_qp_data qp;
    speedmpc_qp_workspace qp_ws;
    double dg[SPEEDMPC_HORIZON], dc[SPEEDMPC_N_C], dd[SPEEDMPC_HORIZON];
    double prepared_x0[2];
    double start_time;
    const double *arg[SPEEDMPC_SZ_ARG];
    double *res[SPEEDMPC_SZ_RES];
    long long int iw[SPEEDMPC_SZ_IW + 1];
    double work[SPEEDMPC_SZ_W + 1];
} speedmpc_workspace;

/* Prepare a workspace; returns 0. */
int speedmpc_init(speedmpc_workspace *ws);

/* Forget the previous plan (the next step starts cold, from the previous command held). */
void speedmpc_reset(speedmpc_workspace *ws);

/* One controller step: SQP to convergence, or (RTI) speedmpc_prepare then speedmpc_feedback.
 * Returns out->status. Never loops beyond the iteration caps and the deadline. */
int speedmpc_step(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out);

/* RTI preparation: everything of a step but the measured state (in->speed and in->load are
 * read only when there is no prediction yet). Returns an enum speedmpc_status. */
int speedmpc_prepare(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out);

/* RTI feedback: the command for the measured state in->speed, in->load. */
int speedmpc_feedback(speedmpc_workspace *ws, const speedmpc_input *in, speedmpc_output *out);

/* The parameter vector of a step from its input alone, written to p (SPEEDMPC_N_P values). */
void speedmpc_parameters(const speedmpc_input *in, double *p);

/* Evaluate the plan's merit function and predicted speeds (SPEEDMPC_HORIZON + 1) for efforts e at
 * parameters p; returns 0, or 1 if the rollout failed. */
int speedmpc_evaluate(speedmpc_workspace *ws, const double *p, const double *e, double *merit, double *speeds);

/* The parameter vector (SPEEDMPC_N_P values) the last step or preparation was built on. */
void speedmpc_last_parameters(const speedmpc_workspace *ws, double *p);

/* The efforts of the last accepted plan (SPEEDMPC_HORIZON values); returns 1 if there is one. */
int speedmpc_plan(const speedmpc_workspace *ws, double *efforts);

/* sizeof(speedmpc_workspace), for callers through a foreign-function interface. */
unsigned long speedmpc_workspace_size(void);

/* Name of a status code, for logs. */
const char *speedmpc_status_name(int status);

#ifdef __cplusplus
}
#endif

#endif
