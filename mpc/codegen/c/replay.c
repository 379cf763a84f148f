/*
 * Replay: the exported MPC fed logged inputs, one step per line, timed in C.
 *
 *   speedmpc_replay inputs.csv commands.csv
 *
 * inputs.csv: a header line, then per step the comma-separated values
 *   speed, load, previous_throttle, previous_brake, payload, gear,
 *   speed_ref[N+1], grade[N], headwind[N], speed_limit[N+1], lead_gap, lead_speed, lead_accel
 * (N = SPEEDMPC_HORIZON; "inf" allowed in speed_limit). commands.csv gets per step the
 * throttle, brake, status, source, iterations, deadline flag, the step's wall time [us] and the
 * feedback phase's time [us] (the whole solve in SQP mode); the median, p99
 * and largest step time go to stdout. Steps run in file order on one workspace (warm starts
 * carry over), as a controller would run them.
 */
#include "speedmpc.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum { N = SPEEDMPC_HORIZON, VALUES = 6 + (N + 1) + N + N + (N + 1) + 3, MAX_STEPS = 100000 };

static double step_us[MAX_STEPS], sorted_us[MAX_STEPS];

static int parse_line(char *line, double *values) {
    char *cursor = line;
    for (int i = 0; i < VALUES; ++i) {
        char *end;
        values[i] = strtod(cursor, &end);
        if (end == cursor) return 0;
        cursor = end;
        if (i + 1 < VALUES) {
            if (*cursor != ',') return 0;
            ++cursor;
        }
    }
    return 1;
}

static int compare_doubles(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    static speedmpc_workspace ws;
    static char line[65536];
    double values[VALUES];
    int steps = 0;
    if (argc != 3) {
        fprintf(stderr, "usage: speedmpc_replay inputs.csv commands.csv\n");
        return 2;
    }
    FILE *in = fopen(argv[1], "r");
    if (!in) {
        fprintf(stderr, "speedmpc_replay: cannot open %s\n", argv[1]);
        return 1;
    }
    FILE *out = fopen(argv[2], "w");
    if (!out) {
        fprintf(stderr, "speedmpc_replay: cannot write %s\n", argv[2]);
        fclose(in);
        return 1;
    }
    speedmpc_init(&ws);
    fprintf(out, "throttle,brake,status,source,iterations,deadline_missed,step_time_us,feedback_time_us\n");
    if (!fgets(line, sizeof line, in)) line[0] = 0; /* header */
    while (fgets(line, sizeof line, in)) {
        speedmpc_input input;
        speedmpc_output command;
        struct timespec start, stop;
        if (steps == MAX_STEPS || !parse_line(line, values)) {
            fprintf(stderr, "speedmpc_replay: %s line %d: expected %d comma-separated numbers\n", argv[1], steps + 2,
                    VALUES);
            fclose(in);
            fclose(out);
            return 1;
        }
        input.speed = values[0];
        input.load = values[1];
        input.previous_throttle = values[2];
        input.previous_brake = values[3];
        input.payload = values[4];
        input.gear = (int)values[5];
        input.speed_ref = values + 6;
        input.grade = values + 6 + N + 1;
        input.headwind = values + 6 + 2 * N + 1;
        input.speed_limit = values + 6 + 3 * N + 1;
        input.lead_gap = values[6 + 4 * N + 2]; /* "inf": no lead */
        input.lead_speed = values[6 + 4 * N + 3];
        input.lead_accel = values[6 + 4 * N + 4];
        clock_gettime(CLOCK_MONOTONIC, &start);
        speedmpc_step(&ws, &input, &command);
        clock_gettime(CLOCK_MONOTONIC, &stop);
        step_us[steps] = (stop.tv_sec - start.tv_sec) * 1e6 + (stop.tv_nsec - start.tv_nsec) * 1e-3;
        fprintf(out, "%.17g,%.17g,%d,%d,%d,%d,%.3f,%.3f\n", command.throttle, command.brake, command.status,
                command.source, command.iterations, command.deadline_missed, step_us[steps],
                1e6 * command.feedback_time);
        steps++;
    }
    fclose(in);
    fclose(out);
    if (steps == 0) {
        fprintf(stderr, "speedmpc_replay: %s has no steps\n", argv[1]);
        return 1;
    }
    memcpy(sorted_us, step_us, (size_t)steps * sizeof(double));
    qsort(sorted_us, (size_t)steps, sizeof(double), compare_doubles);
    printf("steps %d\n", steps);
    printf("step time [us]: median %.1f, p99 %.1f, max %.1f\n", sorted_us[steps / 2],
           sorted_us[(int)floor(0.99 * (steps - 1))], sorted_us[steps - 1]);
    return 0;
}
