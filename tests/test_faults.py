"""Injected MPC faults: the closed loop completes on the fallback, and every fault is counted."""

import numpy as np
import pytest
from faults import FAULT_KINDS, SolverFaults

from speedmpc.models.simulate import Profile
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.simulation.closed_loop import run_closed_loop
from speedmpc.mpc.simulation.metrics import failure_counts
from speedmpc.scenarios.case import DrivingCase

pytestmark = [
    pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
    pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients"),
]

KMH = 1.0 / 3.6
CASE = DrivingCase(duration=20.0, speed_ref=Profile((0.0, 4.0, 8.0), (80 * KMH, 80 * KMH, 90 * KMH)), speed0=80 * KMH)


@pytest.fixture(scope="module")
def mpc(car):
    pi = tune_pi(car, 80 * KMH, 0.5, 60.0, 0.2).settings
    return MPCController(car, MPCSettings(solver="sqp"), pi)


@pytest.fixture(scope="module")
def clean(car, mpc):
    return run_closed_loop(car, mpc, CASE)


def test_without_faults_the_mpc_needs_no_fallback(clean):
    assert clean.success and clean.metrics["fallbacks"] == 0
    assert set(clean.series["solver_status"]) == {"ok"}


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_each_fault_is_caught_and_counted(car, mpc, clean, kind):
    at = [3, 10, 11, 40, 41, 42, 70]
    faults = SolverFaults(mpc, dict.fromkeys(at, kind))
    try:
        r = run_closed_loop(car, mpc, CASE)
    finally:
        faults.remove()
    assert r.success and r.status == "finished" and len(r.t) == len(clean.t)
    assert faults.injected == {kind: len(at)} and faults.injected_at == at
    statuses = r.series["solver_status"]
    assert np.all(statuses[at] != "ok") and np.all(r.series["fallback"][at])
    others = np.setdiff1d(np.arange(len(r.t)), at)
    assert np.all(statuses[others] == "ok") and not np.any(r.series["fallback"][others])
    assert r.metrics["fallbacks"] == len(at)
    counts = failure_counts(statuses, r.series["fallback"])
    assert counts.pop("fallback_applied") == len(at) and sum(counts.values()) == len(at)
    # single failures inside a plan's horizon are bridged by the shifted plan: tracking barely changes
    assert abs(r.metrics["rms_speed_error_mps"] - clean.metrics["rms_speed_error_mps"]) < 0.05


def test_a_long_outage_falls_back_to_the_pi_and_recovers(car, mpc, clean):
    horizon = mpc.settings.horizon
    outage = list(range(20, 20 + horizon + 15))  # longer than one plan: the PI takes over
    schedule = {k: FAULT_KINDS[i % len(FAULT_KINDS)] for i, k in enumerate(outage)}
    faults = SolverFaults(mpc, schedule)
    try:
        r = run_closed_loop(car, mpc, CASE)
    finally:
        faults.remove()
    assert r.success and r.metrics["fallbacks"] == len(outage)
    assert sum(faults.injected.values()) == len(outage) and set(faults.injected) == set(FAULT_KINDS)
    assert np.all(r.series["solver_status"][outage] != "ok")
    # the PI held the car near the reference through the outage, and the MPC took over again after it
    assert np.max(np.abs(r.v - r.v_ref)) < 3.0
    assert np.all(r.series["solver_status"][outage[-1] + 1 :] == "ok")
    assert abs(r.v[-1] - r.v_ref[-1]) < 0.3


def test_an_unknown_fault_kind_is_refused(mpc):
    with pytest.raises(ValueError, match="must be one of"):
        SolverFaults(mpc, {0: "gamma_ray"})
    assert not isinstance(mpc.compiled.step, SolverFaults)
