/* Replays MPC steps on the generated acados solver "speedtrack" and times each one in C.
 *
 * Usage: replay STEPS STAGE_PARAMETERS X0 OUTPUT
 *   STAGE_PARAMETERS  STEPS x (N+1) x NP doubles: the stage parameters of every step
 *   X0                STEPS x NX doubles: the augmented initial state of every step
 *   OUTPUT            written: STEPS rows of (status, iterations, time_tot, wall, u_0 .. u_{N-1}) doubles
 *
 * One solver is created and reused, so warm starts carry over as in a controller. The wall time of a step
 * (clock_gettime, CLOCK_MONOTONIC) spans setting x0 and the parameters, the guess (the previous solution
 * shifted by one stage; at the first step x0 and the previous effort everywhere), the solve and reading the
 * plan; time_tot is acados' own time of the solve. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "acados_c/ocp_nlp_interface.h"
#include "acados_solver_speedtrack.h"

#define N SPEEDTRACK_N
#define NX SPEEDTRACK_NX
#define NU SPEEDTRACK_NU
#define NP SPEEDTRACK_NP
#define COLUMNS (4 + N * NU)
#define EFFORT_PREV 2 /* index of the previous effort in the augmented state */

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double *read_doubles(const char *path, long count)
{
    FILE *file = fopen(path, "rb");
    double *data = malloc(sizeof(double) * (size_t)count);
    if (!file || !data || fread(data, sizeof(double), (size_t)count, file) != (size_t)count) {
        fprintf(stderr, "replay: cannot read %ld doubles from %s\n", count, path);
        exit(2);
    }
    fclose(file);
    return data;
}

int main(int argc, char **argv)
{
    if (argc != 5) {
        fprintf(stderr, "usage: replay STEPS STAGE_PARAMETERS X0 OUTPUT\n");
        return 2;
    }
    long steps = atol(argv[1]);
    double *params = read_doubles(argv[2], steps * (N + 1) * NP);
    double *initial = read_doubles(argv[3], steps * NX);
    double *output = malloc(sizeof(double) * (size_t)(steps * COLUMNS));

    speedtrack_solver_capsule *capsule = speedtrack_acados_create_capsule();
    if (!output || speedtrack_acados_create(capsule)) {
        fprintf(stderr, "replay: speedtrack_acados_create failed\n");
        return 2;
    }
    ocp_nlp_config *config = speedtrack_acados_get_nlp_config(capsule);
    ocp_nlp_dims *dims = speedtrack_acados_get_nlp_dims(capsule);
    ocp_nlp_in *in = speedtrack_acados_get_nlp_in(capsule);
    ocp_nlp_out *out = speedtrack_acados_get_nlp_out(capsule);
    ocp_nlp_solver *solver = speedtrack_acados_get_nlp_solver(capsule);

    static double x[(N + 1) * NX], u[N * NU];
    for (long s = 0; s < steps; s++) {
        double *x0 = initial + s * NX;
        double *row = output + s * COLUMNS;
        double start = now();
        ocp_nlp_constraints_model_set(config, dims, in, 0, "lbx", x0);
        ocp_nlp_constraints_model_set(config, dims, in, 0, "ubx", x0);
        for (int k = 0; k <= N; k++)
            speedtrack_acados_update_params(capsule, k, params + (s * (N + 1) + k) * NP, NP);
        if (s == 0) {
            for (int k = 0; k <= N; k++)
                for (int i = 0; i < NX; i++)
                    x[k * NX + i] = x0[i];
            for (int k = 0; k < N * NU; k++)
                u[k] = x0[EFFORT_PREV];
        } else {
            for (int k = 0; k < N * NX; k++)
                x[k] = x[k + NX];
            for (int k = 0; k < (N - 1) * NU; k++)
                u[k] = u[k + NU];
            for (int i = 0; i < NX; i++)
                x[i] = x0[i];
        }
        for (int k = 0; k < N; k++) {
            ocp_nlp_out_set(config, dims, out, k, "x", x + k * NX);
            ocp_nlp_out_set(config, dims, out, k, "u", u + k * NU);
        }
        ocp_nlp_out_set(config, dims, out, N, "x", x + N * NX);
        int status = speedtrack_acados_solve(capsule);
        for (int k = 0; k < N; k++) {
            ocp_nlp_out_get(config, dims, out, k, "x", x + k * NX);
            ocp_nlp_out_get(config, dims, out, k, "u", u + k * NU);
        }
        ocp_nlp_out_get(config, dims, out, N, "x", x + N * NX);
        double wall = now() - start;
        double time_tot;
        int iterations;
        ocp_nlp_get(config, solver, "time_tot", &time_tot);
        ocp_nlp_get(config, solver, "sqp_iter", &iterations);
        row[0] = status;
        row[1] = iterations;
        row[2] = time_tot;
        row[3] = wall;
        for (int k = 0; k < N * NU; k++)
            row[4 + k] = u[k];
    }

    FILE *file = fopen(argv[4], "wb");
    if (!file || fwrite(output, sizeof(double), (size_t)(steps * COLUMNS), file) != (size_t)(steps * COLUMNS)) {
        fprintf(stderr, "replay: cannot write %s\n", argv[4]);
        return 2;
    }
    fclose(file);
    speedtrack_acados_free(capsule);
    speedtrack_acados_free_capsule(capsule);
    free(params);
    free(initial);
    free(output);
    return 0;
}
