/*
 * Example: the exported MPC driving the exported plant in closed loop.
 *
 *   speedmpc_example [reference.csv [trajectory.csv]]
 *
 * reference.csv has a header line and two columns: time [s] (or position [m] when the header's
 * first name is "s_m") and the reference speed [m/s], linear in between, constant beyond the
 * ends. The road grade, headwind and speed limit of the exporting scenario are built in. The
 * trajectory (one row per controller sample) goes to trajectory.csv; the step times are
 * summarised on stdout. Where the controller returns no command, this example coasts.
 */
#include "speedmpc.h"
#include "speedmpc_generated.h"
#include "speedmpc_plant.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define MAX_ROWS 200000

static double ref_x[MAX_ROWS], ref_v[MAX_ROWS];
static int ref_rows = 0, ref_by_position = 0;

static int read_reference(const char *path) {
    char line[256];
    FILE *file = fopen(path, "r");
    if (!file) {
        fprintf(stderr, "speedmpc_example: cannot open %s\n", path);
        return 1;
    }
    if (!fgets(line, sizeof line, file)) {
        fprintf(stderr, "speedmpc_example: %s is empty\n", path);
        fclose(file);
        return 1;
    }
    ref_by_position = strncmp(line, "s_m", 3) == 0;
    while (fgets(line, sizeof line, file)) {
        if (ref_rows == MAX_ROWS) {
            fprintf(stderr, "speedmpc_example: %s has more than %d rows\n", path, MAX_ROWS);
            fclose(file);
            return 1;
        }
        if (sscanf(line, "%lf,%lf", &ref_x[ref_rows], &ref_v[ref_rows]) != 2) {
            fprintf(stderr, "speedmpc_example: %s row %d: expected two numbers, got: %s", path, ref_rows + 2, line);
            fclose(file);
            return 1;
        }
        if (ref_rows > 0 && !(ref_x[ref_rows] > ref_x[ref_rows - 1])) {
            fprintf(stderr, "speedmpc_example: %s row %d: the first column must increase\n", path, ref_rows + 2);
            fclose(file);
            return 1;
        }
        ref_rows++;
    }
    fclose(file);
    if (ref_rows == 0) {
        fprintf(stderr, "speedmpc_example: %s has no data rows\n", path);
        return 1;
    }
    return 0;
}

static double interpolate(double x) {
    if (x <= ref_x[0]) return ref_v[0];
    if (x >= ref_x[ref_rows - 1]) return ref_v[ref_rows - 1];
    int lo = 0, hi = ref_rows - 1;
    while (hi - lo > 1) {
        int mid = (lo + hi) / 2;
        if (ref_x[mid] <= x) lo = mid; else hi = mid;
    }
    return ref_v[lo] + (x - ref_x[lo]) * (ref_v[hi] - ref_v[lo]) / (ref_x[hi] - ref_x[lo]);
}

static double scalar(int (*f)(const double **, double **, long long int *, double *, int), double x) {
    const double *arg[SPEEDMPC_PROFILE_SZ_ARG] = {&x};
    double y = 0.0, *res[SPEEDMPC_PROFILE_SZ_RES] = {&y};
    long long int iw[SPEEDMPC_PROFILE_SZ_IW + 1];
    double work[SPEEDMPC_PROFILE_SZ_W + 1];
    f(arg, res, iw, work, 0);
    return y;
}

/* Reference, grade, wind and limit over the horizon, as speedmpc.scenarios.case.DrivingCase.preview. */
static void preview(double t, double s, double v, double *ref, double *grade, double *wind, double *limit) {
    const double ts = SPEEDMPC_SAMPLE_TIME;
    double position = s, speed = v;
    for (int k = 0; k <= SPEEDMPC_HORIZON; ++k) {
        double time = t + ts * k;
        if (ref_by_position) {
            if (k > 0) position += speed * ts;
            ref[k] = interpolate(position);
            if (k > 0) speed = ref[k];
        } else {
            ref[k] = interpolate(time);
            if (k > 0) position += 0.5 * ((k == 1 ? v : ref[k - 1]) + ref[k]) * ts;
        }
        limit[k] = scalar(speedmpc_speed_limit, position);
        if (k < SPEEDMPC_HORIZON) {
            grade[k] = scalar(speedmpc_road_grade, position);
            wind[k] = scalar(speedmpc_headwind, time);
        }
    }
}

static int compare_doubles(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    const char *reference_path = argc > 1 ? argv[1] : "reference.csv";
    const char *output_path = argc > 2 ? argv[2] : "trajectory.csv";
    static speedmpc_workspace controller;
    static speedmpc_plant plant;
    static double step_us[MAX_ROWS];
    double ref[SPEEDMPC_HORIZON + 1], grade[SPEEDMPC_HORIZON], wind[SPEEDMPC_HORIZON], limit[SPEEDMPC_HORIZON + 1];
    const double x0[3] = {SPEEDMPC_INITIAL_POSITION, SPEEDMPC_INITIAL_SPEED, SPEEDMPC_INITIAL_LOAD};
    int samples = (int)floor(SPEEDMPC_DURATION / SPEEDMPC_SAMPLE_TIME + 1e-9), no_command = 0, shifted = 0;
    double throttle_prev = SPEEDMPC_INITIAL_LOAD, brake_prev = 0.0;

    if (samples + 1 > MAX_ROWS) {
        fprintf(stderr, "speedmpc_example: duration too long for %d samples\n", MAX_ROWS);
        return 1;
    }
    if (read_reference(reference_path)) return 1;
    speedmpc_init(&controller);
    FILE *out = fopen(output_path, "w");
    if (!out) {
        fprintf(stderr, "speedmpc_example: cannot write %s\n", output_path);
        return 1;
    }
    speedmpc_plant_init(&plant, x0, SPEEDMPC_INITIAL_GEAR, SPEEDMPC_PAYLOAD);
    fprintf(out, "t_s,s_m,v_mps,load,gear,v_ref_mps,throttle,brake,status,source,iterations,step_time_us\n");
    for (int k = 0; k <= samples; ++k) {
        double t = k * SPEEDMPC_SAMPLE_TIME;
        struct timespec start, stop;
        speedmpc_input in;
        speedmpc_output command;
        preview(t, plant.x[0], plant.x[1], ref, grade, wind, limit);
        in.speed = plant.x[1];
        in.load = plant.x[2];
        in.previous_throttle = throttle_prev;
        in.previous_brake = brake_prev;
        in.payload = SPEEDMPC_PAYLOAD;
        in.gear = plant.gearbox.gear;
        in.speed_ref = ref;
        in.grade = grade;
        in.headwind = wind;
        in.speed_limit = limit;
        in.lead_gap = INFINITY; /* the example drives a free road */
        in.lead_speed = in.lead_accel = 0.0;
        clock_gettime(CLOCK_MONOTONIC, &start);
        speedmpc_step(&controller, &in, &command);
        clock_gettime(CLOCK_MONOTONIC, &stop);
        step_us[k] = (stop.tv_sec - start.tv_sec) * 1e6 + (stop.tv_nsec - start.tv_nsec) * 1e-3;
        no_command += command.source == SPEEDMPC_NO_COMMAND;
        shifted += command.source == SPEEDMPC_FROM_SHIFTED_PLAN;
        fprintf(out, "%.6f,%.17g,%.17g,%.17g,%d,%.17g,%.17g,%.17g,%s,%d,%d,%.3f\n", t, plant.x[0], plant.x[1],
                plant.x[2], plant.gearbox.gear, ref[0], command.throttle, command.brake,
                speedmpc_status_name(command.status), command.source, command.iterations, step_us[k]);
        throttle_prev = command.throttle;
        brake_prev = command.brake;
        if (k == samples) break;
        for (int j = 0; j < SPEEDMPC_PLANT_SUBSTEPS; ++j) {
            if (speedmpc_plant_advance(&plant, command.throttle, command.brake, t + j * SPEEDMPC_PLANT_DT)) {
                fprintf(stderr, "speedmpc_example: plant step failed at t = %.2f s\n", t);
                fclose(out);
                return 1;
            }
        }
    }
    fclose(out);
    qsort(step_us, (size_t)samples + 1, sizeof(double), compare_doubles);
    printf("samples %d, shifted-plan %d, no-command %d\n", samples + 1, shifted, no_command);
    printf("step time [us]: median %.1f, p99 %.1f, max %.1f\n", step_us[samples / 2],
           step_us[(int)floor(0.99 * samples)], step_us[samples]);
    return 0;
}
