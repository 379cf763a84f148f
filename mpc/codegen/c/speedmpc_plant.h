/*
 * speedmpc plant: the exported vehicle on the exporting scenario's road, as the Python closed
 * loop simulates it (speedmpc.models.simulate.Plant "rk" with the discrete gearbox of speedmpc.models.gears).
 *
 * One call advances SPEEDMPC_PLANT_DT seconds: the gearbox shift logic, then fixed-step RK4
 * of the vehicle ODE (grade by position and headwind by time are built in), then the state
 * clamps (speed >= 0, load in [0, 1]). Also exported for other simulators:
 * speedmpc_vehicle_ode and speedmpc_vehicle_outputs in speedmpc_generated.h.
 */
#ifndef SPEEDMPC_PLANT_H
#define SPEEDMPC_PLANT_H

#include "speedmpc_config.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Discrete gear state (speedmpc.models.gears.Gearbox). */
typedef struct {
    int gear;               /* engaged gear, 1-based */
    double time_in_gear;    /* [s] */
    double shift_remaining; /* time left in the current shift [s] */
} speedmpc_gearbox;

/* A simulated vehicle: state, gearbox and the generated functions' work arrays. */
typedef struct {
    double x[3];            /* position [m], speed [m/s], engine load [-] */
    speedmpc_gearbox gearbox;
    double payload;         /* extra mass [kg] */
    const double *arg[SPEEDMPC_PLANT_SZ_ARG];
    double *res[SPEEDMPC_PLANT_SZ_RES];
    long long int iw[SPEEDMPC_PLANT_SZ_IW];
    double work[SPEEDMPC_PLANT_SZ_W];
} speedmpc_plant;

/* Set the state, the engaged gear (never shifted before) and the payload. */
void speedmpc_plant_init(speedmpc_plant *plant, const double x[3], int gear, double payload);

/* Overall ratio of the engaged gear (gearbox ratio times that gear's final drive, from
 * speedmpc_overall_ratios of speedmpc_config.h; the vehicle ODE's overall_ratio input) and share of
 * torque transmitted now (reduced during a shift). */
double speedmpc_gearbox_ratio(const speedmpc_gearbox *gearbox);
double speedmpc_gearbox_shift_factor(const speedmpc_gearbox *gearbox);

/* Advance the shift logic by dt at a road speed [m/s] and throttle. */
void speedmpc_gearbox_update(speedmpc_gearbox *gearbox, double speed, double throttle, double dt);

/* Advance the vehicle by SPEEDMPC_PLANT_DT from time t [s] with the inputs held; 0 on success. */
int speedmpc_plant_advance(speedmpc_plant *plant, double throttle, double brake, double t);

/* sizeof(speedmpc_plant), for callers through a foreign-function interface. */
unsigned long speedmpc_plant_size(void);

#ifdef __cplusplus
}
#endif

#endif
