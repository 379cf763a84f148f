"""Functions compiled to C (speedmpc.models.compiled) and the compiled plant: the same numbers as CasADi's VM."""

import casadi as ca
import numpy as np
import pytest

from speedmpc.models import compiled
from speedmpc.models.compiled import NumpyCall, compile_functions
from speedmpc.models.dynamics import OUTPUT_NAMES
from speedmpc.models.errors import CompileError
from speedmpc.models.simulate import Plant, Profile, simulate


def _pair():
    x, y = ca.SX.sym("x", 2), ca.SX.sym("y")
    f = ca.Function("f_test", [x, y], [ca.vertcat(ca.exp(x[0]) * y, ca.log1p(x[1] ** 2)), ca.sin(y) + x[0]])
    g = ca.Function("g_test", [x], [ca.sqrt(x) * 3.0])
    return f, g


def test_compiled_functions_equal_the_virtual_machine_and_are_cached(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    f, g = _pair()
    built = compile_functions([f, g], "pair")
    libraries = list(tmp_path.glob("pair_*.so"))
    assert len(libraries) == 1
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.uniform(0.0, 3.0, 2), rng.uniform(-2.0, 2.0)
        for function, args in ((f, [x, y]), (g, [x])):
            for got, expected in zip(built[function.name()].call(args), function.call(args)):
                np.testing.assert_array_equal(np.array(got), np.array(expected))  # to the last bit
    stamp = libraries[0].stat().st_mtime_ns
    assert compile_functions([f, g], "pair")["g_test"] is built["g_test"]  # loaded once, not rebuilt
    assert libraries[0].stat().st_mtime_ns == stamp


def test_numpy_call_matches_the_function_and_rejects_sparse_outputs(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    f, _ = _pair()
    call = NumpyCall(compile_functions([f], "single")["f_test"])
    a, b = call(np.array([0.5, 1.5]), 2.0)
    expected = f(np.array([0.5, 1.5]), 2.0)
    np.testing.assert_array_equal(a, np.array(expected[0]))
    np.testing.assert_array_equal(b, np.array(expected[1]))
    x = ca.SX.sym("x", 2)
    with pytest.raises(ValueError, match="output 0 of sparse_out is sparse: outputs must be dense"):
        NumpyCall(ca.Function("sparse_out", [x], [ca.diag(x)]))


def test_numpy_call_gives_the_outputs_of_an_ordinary_call_for_matrices():
    x, y = ca.SX.sym("x", 3, 2), ca.SX.sym("y", 2)
    f = ca.Function("f", [x, y], [ca.vertcat(x @ y, ca.sin(x[0, 1]) * y).T @ ca.DM([[1.0, 2.0, 3.0, 4.0, 5.0]]).T])
    g = ca.Function("g", [x, y], [ca.repmat(x, 2, 3) * y[0] - y[1]])  # 6 x 6
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(3, 2)), rng.normal(size=(2, 1))
    for function in (f, g):
        np.testing.assert_array_equal(NumpyCall(function)(a, b)[0], np.array(function(a, b)))


def test_missing_compiler_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler")
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(CompileError, match="no C compiler found .* run without compiled=True"):
        compile_functions([_pair()[1]], "nothing")


def test_compiler_failure_names_the_command(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    fake = tmp_path / "fakecc"
    fake.write_text("#!/bin/sh\necho 'fakecc: broken' >&2\nexit 3\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    with pytest.raises(CompileError, match=r"fakecc .* failed \(3\): fakecc: broken"):
        compile_functions([_pair()[1]], "broken")
    assert not list(tmp_path.glob("broken_*.so"))  # nothing half-built is left to be loaded later


def test_compiled_plant_only_for_rk(car):
    with pytest.raises(ValueError, match="compiled = True needs method = 'rk', got method = 'cvodes'"):
        Plant(car, 0.01, "cvodes", compiled=True)


def test_compiled_drive_equals_the_virtual_machine(car):
    hills = Profile((0.0, 300.0, 900.0, 1500.0), (0.0, 0.04, -0.03, 0.0))
    gusts = Profile((0.0, 100.0, 200.0), (0.0, 8.0, -3.0))

    def throttle(t):
        return 0.8 if (t % 40.0) < 18.0 else 0.1

    def brake(t):
        return 0.4 if 30.0 <= (t % 40.0) < 36.0 else 0.0

    runs = [simulate(car, 200.0, throttle, brake, load0=0.0, grade=hills, wind=gusts, compiled=c)
            for c in (False, True)]
    assert np.count_nonzero(np.diff(runs[0].gear)) >= 4
    np.testing.assert_array_equal(runs[1].gear, runs[0].gear)
    for name in ("s", "v", "load"):
        np.testing.assert_allclose(getattr(runs[1], name), getattr(runs[0], name), rtol=1e-14, atol=1e-12)
    for name, values in runs[0].outputs.items():
        np.testing.assert_allclose(runs[1].outputs[name], values, rtol=1e-13, atol=1e-10, err_msg=name)


def test_compiled_steps_of_any_length_equal_the_virtual_machine(car):
    vm, c = Plant(car, 0.01, "rk"), Plant(car, 0.01, "rk", compiled=True)
    x = np.array([0.0, 12.0, 0.4])
    for m in (1, 3, 20, 255, 600):  # not only the compiled powers of two, and beyond the longest chunk
        controls = np.column_stack([np.linspace(0.2, 0.9, m), np.zeros(m)])
        times = np.arange(m) * 0.01
        np.testing.assert_allclose(c.steps(x, controls, 100.0, 2.1, 1.0, times),
                                   vm.steps(x, controls, 100.0, 2.1, 1.0, times), rtol=1e-14, atol=1e-12)


def test_compiled_steps_give_the_outputs_at_the_start_of_each_step(car):
    hills = Profile((0.0, 50.0, 120.0), (0.0, 0.05, -0.02))
    gusts = Profile((0.0, 1.0, 2.0), (0.0, 6.0, -2.0))
    plant = Plant(car, 0.01, "rk", hills, gusts, compiled=True)
    x = np.array([10.0, 12.0, 0.4])
    m = 300
    controls = np.column_stack([np.linspace(0.2, 0.9, m), np.r_[np.zeros(200), np.full(100, 0.3)]])
    times = 1.5 + np.arange(m) * 0.01
    states, outputs = plant.steps_with_outputs(x, controls, 80.0, 2.1, 0.6, times, 3)
    np.testing.assert_array_equal(states, plant.steps(x, controls, 80.0, 2.1, 0.6, times))
    starts = np.vstack([x, states[:-1]])
    d = np.vstack([hills(starts[:, 0]), gusts(times), np.full(m, 80.0)])
    vm = Plant(car, 0.01, "rk", hills, gusts)
    held = [np.full((1, m), value) for value in (2.1, 0.6, 3)]
    expected = vm.evaluate_outputs(starts.T, controls.T, d, *held)
    assert outputs.shape == (len(OUTPUT_NAMES), m)
    for row, name in zip(outputs, OUTPUT_NAMES):
        np.testing.assert_allclose(row, expected[name], rtol=1e-13, atol=1e-10, err_msg=name)
    with pytest.raises(ValueError, match="needs a compiled plant"):
        vm.steps_with_outputs(x, controls, 80.0, 2.1, 0.6, times, 3)


def test_a_missing_compiler_reaches_the_command_line_as_one_line(tmp_path, monkeypatch, capsys):
    from speedmpc.mpc import cli
    from speedmpc.mpc.cli import validate

    monkeypatch.setenv("CC", "no-such-compiler")
    monkeypatch.setenv("PATH", str(tmp_path))

    def needs_a_compiler(progress):
        compile_functions([_pair()[1]], "nothing")

    monkeypatch.setattr(validate, "run_validation", needs_a_compiler)
    assert cli.main(["validate", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("speedmpc: error: no C compiler found")
