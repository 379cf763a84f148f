/* speedmpc plant: gearbox logic and one plant step (see speedmpc_plant.h). */
#include "speedmpc_plant.h"
#include "speedmpc_generated.h"

#include <math.h>

void speedmpc_plant_init(speedmpc_plant *plant, const double x[3], int gear, double payload) {
    for (int i = 0; i < 3; ++i) plant->x[i] = x[i];
    plant->gearbox.gear = gear;
    plant->gearbox.time_in_gear = INFINITY;
    plant->gearbox.shift_remaining = 0.0;
    plant->payload = payload;
}

unsigned long speedmpc_plant_size(void) { return (unsigned long)sizeof(speedmpc_plant); }

double speedmpc_gearbox_ratio(const speedmpc_gearbox *gearbox) {
    return speedmpc_overall_ratios[gearbox->gear - 1];
}

double speedmpc_gearbox_shift_factor(const speedmpc_gearbox *gearbox) {
    return gearbox->shift_remaining > 0 ? SPEEDMPC_SHIFT_TORQUE_FACTOR : 1.0;
}

static double input_speed(double speed, int gear) {
    return speed * speedmpc_overall_ratios[gear - 1] / SPEEDMPC_TYRE_RADIUS;
}

static double downshift_speed(double throttle) {
    return SPEEDMPC_DOWNSHIFT_SPEED_0 + throttle * (SPEEDMPC_DOWNSHIFT_SPEED_1 - SPEEDMPC_DOWNSHIFT_SPEED_0);
}

static double full_load(double engine_speed) {
    const double *arg[SPEEDMPC_FULL_LOAD_SZ_ARG] = {&engine_speed};
    double torque = 0.0, *res[SPEEDMPC_FULL_LOAD_SZ_RES] = {&torque};
    long long int iw[SPEEDMPC_FULL_LOAD_SZ_IW + 1];
    double work[SPEEDMPC_FULL_LOAD_SZ_W + 1];
    speedmpc_full_load_torque(arg, res, iw, work, 0);
    return torque;
}

/* Anti-hunting: the next gear must deliver today's engine power with a reserve. */
static int next_gear_holds(const speedmpc_gearbox *gearbox, double speed, double throttle, double engine) {
    double after = input_speed(speed, gearbox->gear + 1);
    double power = throttle * full_load(engine) * engine;
    double available = full_load(after) * after;
    double needed = 1.0;
    if (available > 0) {
        double share = SPEEDMPC_UPSHIFT_RESERVE * power / available;
        needed = share < 1.0 ? share : 1.0;
    }
    return after > downshift_speed(needed);
}

static void shift(speedmpc_gearbox *gearbox, int direction) {
    gearbox->gear += direction;
    gearbox->time_in_gear = 0.0;
    gearbox->shift_remaining = SPEEDMPC_SHIFT_DURATION;
}

void speedmpc_gearbox_update(speedmpc_gearbox *gearbox, double speed, double throttle, double dt) {
    double remaining = gearbox->shift_remaining - dt;
    gearbox->time_in_gear += dt;
    gearbox->shift_remaining = remaining > 0.0 ? remaining : 0.0;
    if (gearbox->shift_remaining > 0) return;
    if (gearbox->time_in_gear < SPEEDMPC_MIN_TIME_IN_GEAR) return;
    double up = SPEEDMPC_UPSHIFT_SPEED_0 + throttle * (SPEEDMPC_UPSHIFT_SPEED_1 - SPEEDMPC_UPSHIFT_SPEED_0);
    double down = downshift_speed(throttle);
    double engine = input_speed(speed, gearbox->gear);
    if (engine > up && gearbox->gear < SPEEDMPC_N_GEARS && next_gear_holds(gearbox, speed, throttle, engine))
        shift(gearbox, +1);
    else if (engine < down && gearbox->gear > SPEEDMPC_START_GEAR)
        shift(gearbox, -1);
}

int speedmpc_plant_advance(speedmpc_plant *plant, double throttle, double brake, double t) {
    double p[6], xf[3];
    speedmpc_gearbox_update(&plant->gearbox, plant->x[1], throttle, SPEEDMPC_PLANT_DT);
    p[0] = throttle;
    p[1] = brake;
    p[2] = plant->payload;
    p[3] = speedmpc_gearbox_ratio(&plant->gearbox);
    p[4] = speedmpc_gearbox_shift_factor(&plant->gearbox);
    p[5] = t;
    plant->arg[0] = plant->x;
    plant->arg[1] = p;
    plant->res[0] = xf;
    if (speedmpc_plant_step(plant->arg, plant->res, plant->iw, plant->work, 0)) return 1;
    plant->x[0] = xf[0];
    plant->x[1] = 0.0 > xf[1] ? 0.0 : xf[1];
    plant->x[2] = 0.0 > xf[2] ? 0.0 : xf[2];
    plant->x[2] = 1.0 < plant->x[2] ? 1.0 : plant->x[2];
    return 0;
}
