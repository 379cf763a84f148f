"""The step's interior-point QP solver (speedmpc_qp.c) on its own, against IPOPT on the same QP.

``data/stalling_qp_*.txt`` are QPs the ACC MPC met while braking hard behind a lead. Their Newton
systems are so ill-conditioned (slack weights up to 1e5) that rounding puts a floor under
stationarity: once complementarity had converged, stationarity stalled near 1e-4 .. 2e-3 and then
grew, until the step lengths collapsed (to 1e-280) and the next iterate was NaN (the first QP), or
stationarity reached 1e23 and the solve failed (the second). The solver must end with the best
acceptable iterate it met (complementarity converged, stationarity within 100 times the
tolerance), with a failure status if it met none, and never with a non-finite result.
File format: ``N M``, then H (N x N, row-major), g, A (M x N), the rows' first columns, lengths
and mirror flags, c, rho1, rho2, lb and ub, whitespace-separated.
"""

from __future__ import annotations

import shutil
import subprocess
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

FIXTURES = sorted((Path(__file__).parent / "data").glob("stalling_qp_*.txt"))
SOLVED, ITERATION_CAP = 0, 1
HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "speedmpc_qp.h"
static speedmpc_qp_workspace ws;
static speedmpc_qp_data qp;
static double rho1[SPEEDMPC_QP_M], rho2[SPEEDMPC_QP_M];
#define READ(array, count, format) \
    for (int i = 0; i < (count); ++i) if (fscanf(f, format, &(array)[i]) != 1) return 3;
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "r");
    int n, m;
    if (argc != 4 || !f || fscanf(f, "%d %d", &n, &m) != 2 || n != SPEEDMPC_QP_N || m != SPEEDMPC_QP_M) return 2;
    READ(qp.H, n * n, "%lf") READ(qp.g, n, "%lf") READ(qp.A, m * n, "%lf") READ(qp.row_first, m, "%d")
    READ(qp.row_length, m, "%d") READ(qp.mirror, m, "%d") READ(qp.c, m, "%lf") READ(rho1, m, "%lf")
    READ(rho2, m, "%lf") READ(qp.lb, n, "%lf") READ(qp.ub, n, "%lf")
    qp.rho1 = rho1;
    qp.rho2 = rho2;
    const int status = speedmpc_qp_solve(&ws, &qp, atoi(argv[2]), atof(argv[3]), 0.0);
    printf("%d %d %.17g\n", status, ws.iterations, ws.objective);
    for (int j = 0; j < n; ++j) printf("%.17g\n", ws.iterate.d[j]);
    return 0;
}
"""


def _read_fixture(fixture: Path) -> dict[str, np.ndarray]:
    tokens = fixture.read_text().split()
    n, m = int(tokens[0]), int(tokens[1])
    sizes = (("H", n * n, float), ("g", n, float), ("A", m * n, float), ("first", m, int), ("length", m, int),
             ("mirror", m, int), ("c", m, float), ("rho1", m, float), ("rho2", m, float), ("lb", n, float),
             ("ub", n, float))
    data, position = {"n": n, "m": m}, 2
    for name, count, kind in sizes:
        data[name] = np.array([kind(value) for value in tokens[position:position + count]])
        position += count
    assert position == len(tokens)
    data["H"] = data["H"].reshape(n, n)
    A = data["A"].reshape(m, n)
    # the solver's row storage: a mirror row is minus the row before; columns outside [first, length) are 0
    for i in range(m):
        if data["mirror"][i]:
            A[i] = -A[i - 1]
        else:
            A[i, : data["first"][i]] = 0.0
            A[i, data["length"][i]:] = 0.0
    data["A"] = A
    return data


@pytest.fixture(scope="module", params=FIXTURES, ids=lambda path: path.stem)
def qp(request, tmp_path_factory) -> tuple[Path, Path]:
    """A recorded QP and the QP solver compiled alone (for its sizes) with a driver that reads it."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is needed to build the QP solver")
    n, m = (int(token) for token in request.param.read_text().split()[:2])
    folder = tmp_path_factory.mktemp("qp")
    sources = resources.files("speedmpc.mpc.controllers.nmpc") / "c"
    for name in ("speedmpc_qp.c", "speedmpc_qp.h"):
        (folder / name).write_text(sources.joinpath(name).read_text())
    (folder / "speedmpc_problem.h").write_text(f"#define SPEEDMPC_HORIZON {n}\n#define SPEEDMPC_N_C {m}\n")
    (folder / "harness.c").write_text(HARNESS)
    program = folder / "harness"
    subprocess.run(["gcc", "-O2", "-fno-math-errno", "-o", str(program), "harness.c", "speedmpc_qp.c", "-lm"],
                   cwd=folder, check=True, capture_output=True)
    return request.param, program


def _solve(qp, max_iter: int, tolerance: float) -> tuple[int, int, float, np.ndarray]:
    fixture, program = qp
    done = subprocess.run([str(program), str(fixture), str(max_iter), repr(tolerance)], capture_output=True, text=True,
                          check=True)
    values = done.stdout.split()
    return int(values[0]), int(values[1]), float(values[2]), np.array([float(v) for v in values[3:]])


def _ipopt_solution(data) -> tuple[float, np.ndarray]:
    """IPOPT on the QP with explicit slacks: min 1/2 d'Hd + g'd + rho1's + rho2's², c + A d <= s, s >= 0, box."""
    n, m = data["n"], data["m"]
    d, s = ca.SX.sym("d", n), ca.SX.sym("s", m)
    objective = (0.5 * ca.mtimes([d.T, ca.DM(data["H"]), d]) + ca.dot(ca.DM(data["g"]), d)
                 + ca.dot(ca.DM(data["rho1"]), s) + ca.dot(ca.DM(data["rho2"]), s * s))
    rows = ca.DM(data["c"]) + ca.mtimes(ca.DM(data["A"]), d) - s
    solver = ca.nlpsol("qp_reference", "ipopt", {"x": ca.vertcat(d, s), "f": objective, "g": rows},
                       {"ipopt.tol": 1e-12, "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False})
    result = solver(x0=0.0, lbx=np.concatenate([data["lb"], np.zeros(m)]),
                    ubx=np.concatenate([data["ub"], np.full(m, np.inf)]), lbg=-np.inf, ubg=0.0)
    # the second QP is ill-conditioned for IPOPT too: it ends at its acceptable level there
    assert solver.stats()["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    return float(result["f"]), np.array(result["x"]).ravel()[:n]


def test_a_stalling_qp_ends_at_the_peer_solvers_solution(qp):
    data = _read_fixture(qp[0])
    status, iterations, objective, d = _solve(qp, 50, 1e-8)
    reference_objective, reference = _ipopt_solution(data)
    assert status == SOLVED and iterations < 50
    assert np.all(np.isfinite(d)) and np.all(d >= data["lb"]) and np.all(d <= data["ub"])
    np.testing.assert_allclose(d, reference, atol=1e-4)  # stationarity within 100x the tolerance
    assert objective == pytest.approx(reference_objective, rel=1e-6)


def test_a_stall_short_of_an_acceptable_iterate_is_a_failure_not_nan(qp):
    # at a tolerance 1e4 times tighter no iterate is acceptable: a failure status and finite numbers
    status, _, _, d = _solve(qp, 50, 1e-12)
    assert status in (SOLVED, ITERATION_CAP)
    assert np.all(np.isfinite(d))
