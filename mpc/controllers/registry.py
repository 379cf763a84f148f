"""Controllers by name: the settings a scenario's controller tables give, and the controllers built from them.

Controller tables of a scenario file map onto the controllers' settings:

* ``[controllers.mpc]``: any :class:`speedmpc.mpc.controllers.nmpc.controller.MPCSettings` field
  except ``sample_time`` and ``comfort`` (both from the scenario);
* ``[controllers.pi]``: ``crossover`` [rad/s], ``phase_margin`` [deg], ``tune_speed_kmh``
  (operating point of the tuning, default the initial reference or 50 km/h) and the
  :class:`speedmpc.mpc.controllers.pi.controller.PISettings` options ``anti_windup``,
  ``tracking_time``, ``feedforward``, ``gain_schedule``;
* ``[controllers.eco]``: the MPC's settings (the tracking MPC's, ``w_rate`` 20 unless set:
  :data:`speedmpc.mpc.eco.controller.TRACKING_DEFAULTS`) and the eco planner's
  ``lookahead_m``, ``band_pct`` (``[low, high]``), ``time_weight`` [kg/s], ``distance_step_m``,
  ``speed_step_mps``, ``gears`` and ``accel_weight`` (:class:`speedmpc.mpc.eco.planner.EcoSettings`);
* ``[controllers.acc]``: any :class:`speedmpc.mpc.controllers.acc.gap_feedback.GapFeedbackSettings`
  field except ``sample_time`` and ``comfort`` (the constant-time-gap ACC; a scenario with a
  ``[lead]``);
* ``[controllers.sumo_acc]``: any :class:`speedmpc.mpc.controllers.lpf.laws.SumoACC` field (SUMO's
  ACC behind the scenario's ``[lead]``, costed on the vehicle; SUMO's CC settings of the vehicle
  class);
* ``[controllers.lpf]``: ``model`` (``"sumo"``: SUMO's CC with the vType defaults of the
  vehicle class, or ``"thesis"``) and that model's settings (e.g. ``tau_engine``,
  ``speed_checks``).

All controllers of a closed-loop scenario use its sample time and comfort limits; the MPC's
fallback is a PI tuned like the scenario's PI.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from speedmpc.models.checks import is_finite_real
from speedmpc.models.constants import KMH
from speedmpc.models.dynamics import VehicleModel
from speedmpc.models.errors import SettingError
from speedmpc.models.trim import cruise_point
from speedmpc.mpc.controllers.acc.gap_feedback import GapFeedbackACC, GapFeedbackSettings
from speedmpc.mpc.controllers.base import Controller
from speedmpc.mpc.controllers.lpf.costing import run_lpf, run_sumo_acc
from speedmpc.mpc.controllers.lpf.laws import SumoACC, SumoCC, ThesisLPF
from speedmpc.mpc.controllers.nmpc.controller import MPCController, MPCSettings
from speedmpc.mpc.controllers.pi.controller import PIController, PISettings
from speedmpc.mpc.controllers.pi.tuning import tune_pi
from speedmpc.mpc.eco.controller import TRACKING_DEFAULTS, EcoMPCController
from speedmpc.mpc.eco.planner import EcoSettings
from speedmpc.mpc.simulation.closed_loop import RunResult
from speedmpc.scenarios.case import ComfortLimits, DrivingCase
from speedmpc.scenarios.errors import ScenarioFileError
from speedmpc.scenarios.routes import road_route
from speedmpc.scenarios.scenario import Scenario

_PI_TUNING_KEYS = {"crossover", "phase_margin", "tune_speed_kmh"}
_PI_OPTION_KEYS = {"anti_windup", "tracking_time", "feedforward", "gain_schedule"}


def _settings(scenario: Scenario, name: str, cls, table: dict, fixed: dict, extra_keys=frozenset()):
    """Build a settings dataclass from a controller table; errors name the scenario field."""
    allowed = {f.name for f in dataclasses.fields(cls)} - set(fixed)
    for key, value in table.items():
        if key not in allowed | set(extra_keys):
            raise ScenarioFileError(
                scenario.path,
                f"controllers.{name}.{key}",
                value,
                f"unknown setting; allowed: {sorted(allowed | set(extra_keys))}",
            )
    try:
        return cls(**{k: v for k, v in table.items() if k in allowed}, **fixed)
    except (TypeError, ValueError) as exc:
        raise _setting_error(scenario, name, table, exc) from None


def _setting_error(scenario: Scenario, name: str, table: dict, exc: Exception) -> ScenarioFileError:
    """A settings error as a scenario error naming ``controllers.<name>.<field>`` where it can."""
    if isinstance(exc, SettingError) and exc.field in table:
        return ScenarioFileError(scenario.path, f"controllers.{name}.{exc.field}", exc.value, exc.allowed)
    return ScenarioFileError(scenario.path, f"controllers.{name}", table, str(exc))


def _check_pi_table(scenario: Scenario, table: dict) -> None:
    for key, value in table.items():
        if key not in _PI_TUNING_KEYS | _PI_OPTION_KEYS:
            raise ScenarioFileError(
                scenario.path,
                f"controllers.pi.{key}",
                value,
                f"unknown setting; allowed: {sorted(_PI_TUNING_KEYS | _PI_OPTION_KEYS)}",
            )
    for key in ("crossover", "phase_margin", "tune_speed_kmh"):
        value = table.get(key, 1.0)
        if not (is_finite_real(value) and value > 0):
            raise ScenarioFileError(scenario.path, f"controllers.pi.{key}", value, "must be a positive number")


def _pi_settings(scenario: Scenario, model: VehicleModel, table: dict, comfort: ComfortLimits) -> PISettings:
    """The tuned PI settings; a tuning point or request the vehicle cannot meet is named as such.

    The PI is tuned at a steady cruise on a flat road; a vehicle without one there is
    reported on ``controllers.pi.tune_speed_kmh`` if the scenario sets it, else on the
    vehicle. A crossover and phase margin no PI reaches on the vehicle is reported on the
    setting the scenario gives, else on the vehicle (the default tuning does not fit it).
    """
    _check_pi_table(scenario, table)
    initial = scenario.case.speed_ref(0.0) if scenario.case.speed_ref is not None else 0.0
    speed = table.get("tune_speed_kmh", max(initial / KMH, 50.0)) * KMH
    point = f"{speed / KMH:g} km/h on a flat road"
    try:
        cruise_point(model, speed)
    except ValueError as exc:
        reason = f"the PI is tuned at a steady cruise at {point}, and the vehicle has none there ({exc})"
        if "tune_speed_kmh" in table:
            raise ScenarioFileError(
                scenario.path, "controllers.pi.tune_speed_kmh", table["tune_speed_kmh"], reason
            ) from None
        raise ScenarioFileError(
            scenario.path,
            "vehicle",
            scenario.vehicle.name,
            f"{reason}; the tuning point is the initial reference (at least 50 km/h): "
            "set controllers.pi.tune_speed_kmh to a speed the vehicle can cruise at",
        ) from None
    options = {k: v for k, v in table.items() if k in _PI_OPTION_KEYS}
    try:
        return tune_pi(
            model,
            speed,
            table.get("crossover", 0.5),
            table.get("phase_margin", 60.0),
            scenario.sample_time,
            comfort=comfort,
            **options,
        ).settings
    except SettingError as exc:
        raise _setting_error(scenario, "pi", table, exc) from None
    except (TypeError, ValueError) as exc:
        given = [k for k in ("crossover", "phase_margin") if k in table]
        if given:
            raise ScenarioFileError(scenario.path, f"controllers.pi.{given[0]}", table[given[0]], str(exc)) from None
        raise ScenarioFileError(
            scenario.path,
            "vehicle",
            scenario.vehicle.name,
            f"the PI's default tuning (crossover 0.5 rad/s, phase margin 60 deg at {point}) does not fit this "
            f"vehicle ({exc}); set controllers.pi.crossover and phase_margin for it",
        ) from None


def lpf_settings(scenario: Scenario, table: dict) -> SumoCC | ThesisLPF:
    """The LPF settings of a scenario's ``[controllers.lpf]`` table."""
    table = dict(table)
    model = table.pop("model", "sumo")
    if model not in ("sumo", "thesis"):
        raise ScenarioFileError(scenario.path, "controllers.lpf.model", model, "must be 'sumo' or 'thesis'")
    if model == "sumo":
        base = SumoCC.truck() if scenario.heavy else SumoCC.passenger()
    else:
        base = ThesisLPF.truck() if scenario.heavy else ThesisLPF.car()
    allowed = {f.name for f in dataclasses.fields(base)}
    for key, value in table.items():
        if key not in allowed:
            raise ScenarioFileError(
                scenario.path,
                f"controllers.lpf.{key}",
                value,
                f"unknown setting for model '{model}'; allowed: {sorted(allowed)}",
            )
    try:
        return base.with_changes(**table)
    except (TypeError, ValueError) as exc:
        raise _setting_error(scenario, "lpf", table, exc) from None


def mpc_settings(scenario: Scenario, model: VehicleModel) -> tuple[MPCSettings, PISettings]:
    """The MPC settings of a scenario's ``[controllers.mpc]`` (defaults if absent) and its PI fallback's."""
    comfort = scenario.case.comfort
    fallback = _pi_settings(scenario, model, scenario.controllers.get("pi", {}), comfort)
    fixed = {"sample_time": scenario.sample_time, "comfort": comfort}
    return _settings(scenario, "mpc", MPCSettings, scenario.controllers.get("mpc", {}), fixed), fallback


def _check_mpc_table(scenario: Scenario, table: dict) -> None:
    fixed = {"sample_time": scenario.sample_time, "comfort": scenario.case.comfort}
    _settings(scenario, "mpc", MPCSettings, table, fixed)


def _build_mpc(scenario: Scenario, model: VehicleModel) -> MPCController:
    return MPCController(model, *mpc_settings(scenario, model))


ECO_KEYS = {
    "lookahead_m": "lookahead",
    "band_pct": "band",
    "time_weight": "time_weight",
    "distance_step_m": "distance_step",
    "speed_step_mps": "speed_step",
    "gears": "gears",
    "accel_weight": "accel_weight",
}
"""Keys of ``[controllers.eco]`` beyond the MPC's, and the :class:`EcoSettings` field each sets."""


def eco_settings(scenario: Scenario, model: VehicleModel) -> tuple[MPCSettings, PISettings, EcoSettings]:
    """The tracking MPC's, its fallback's and the planner's settings of a scenario's ``[controllers.eco]``."""
    table = scenario.controllers.get("eco", {})
    fallback = _pi_settings(scenario, model, scenario.controllers.get("pi", {}), scenario.case.comfort)
    return _eco_tracking_settings(scenario, table), fallback, _eco_planner_settings(scenario, table)


def _eco_tracking_settings(scenario: Scenario, table: dict) -> MPCSettings:
    fixed = {"sample_time": scenario.sample_time, "comfort": scenario.case.comfort}
    tracking = TRACKING_DEFAULTS | {k: v for k, v in table.items() if k not in ECO_KEYS}
    return _settings(scenario, "eco", MPCSettings, tracking, fixed, extra_keys=ECO_KEYS)


def _eco_planner_settings(scenario: Scenario, table: dict) -> EcoSettings:
    eco = {}
    for key, field in ECO_KEYS.items():
        if key not in table:
            continue
        value = table[key]
        if key == "band_pct":
            if not (isinstance(value, list) and len(value) == 2 and all(is_finite_real(v) for v in value)):
                raise ScenarioFileError(scenario.path, "controllers.eco.band_pct", value, "must be [low, high] in %")
            value = (value[0] / 100.0, value[1] / 100.0)
        elif key != "gears" and not is_finite_real(value):
            raise ScenarioFileError(scenario.path, f"controllers.eco.{key}", value, "must be a finite number")
        eco[field] = value
    try:
        return EcoSettings(**eco)
    except SettingError as exc:
        key = next((k for k, f in ECO_KEYS.items() if f == exc.field), exc.field)
        raise ScenarioFileError(scenario.path, f"controllers.eco.{key}", table.get(key), exc.allowed) from None


def _check_eco_table(scenario: Scenario, table: dict) -> None:
    _eco_tracking_settings(scenario, table)
    _eco_planner_settings(scenario, table)


def _build_eco(scenario: Scenario, model: VehicleModel) -> EcoMPCController:
    mpc, fallback, eco = eco_settings(scenario, model)
    case = scenario.case
    fastest = max(case.speed_ref.y) * (1.0 + eco.band[1]) + 1.0
    length = max(case.position0, 0.0) + case.duration * fastest + 2.0 * eco.lookahead
    road = road_route(case.grade, length, case.speed_limit, scenario.name)
    return EcoMPCController(model, mpc, fallback, eco, road, case.payload, tuple(sorted(set(case.speed_ref.y))))


def _build_pi(scenario: Scenario, model: VehicleModel) -> PIController:
    return PIController(model, _pi_settings(scenario, model, scenario.controllers.get("pi", {}), scenario.case.comfort))


def _acc_settings(scenario: Scenario, table: dict) -> GapFeedbackSettings:
    fixed = {"sample_time": scenario.sample_time, "comfort": scenario.case.comfort}
    return _settings(scenario, "acc", GapFeedbackSettings, table, fixed)


def _check_acc_table(scenario: Scenario, table: dict) -> None:
    _acc_settings(scenario, table)
    if scenario.case.lead is None:
        raise ScenarioFileError(scenario.path, "controllers.acc", table,
                                "the ACC follows a lead vehicle: the scenario needs a [lead] table")


def _build_acc(scenario: Scenario, model: VehicleModel) -> GapFeedbackACC:
    _check_acc_table(scenario, scenario.controllers.get("acc", {}))
    return GapFeedbackACC(model, _acc_settings(scenario, scenario.controllers.get("acc", {})))


def _sumo_acc_settings(scenario: Scenario, table: dict) -> SumoACC:
    if scenario.case.lead is None:
        raise ScenarioFileError(scenario.path, "controllers.sumo_acc", table,
                                "SUMO's ACC follows a lead vehicle: the scenario needs a [lead] table")
    return _settings(scenario, "sumo_acc", SumoACC, table, {})


def _run_sumo_acc(scenario: Scenario, model: VehicleModel, case: DrivingCase) -> RunResult:
    cc = SumoCC.truck() if scenario.heavy else SumoCC.passenger()
    return run_sumo_acc(model, case, cc, _sumo_acc_settings(scenario, scenario.controllers["sumo_acc"]))


def _run_lpf(scenario: Scenario, model: VehicleModel, case: DrivingCase) -> RunResult:
    return run_lpf(model, case, lpf_settings(scenario, scenario.controllers["lpf"]))


@dataclass(frozen=True)
class ControllerEntry:
    """How the controller of a scenario's ``[controllers.<name>]`` table is checked, built and run.

    Attributes
    ----------
    name : str
        The table name.
    check_table : callable
        ``check_table(scenario, table)`` raises :class:`ScenarioFileError` for an unknown or
        invalid setting, without building anything.
    build : callable or None
        ``build(scenario, model) -> Controller`` for a feedback controller run on the plant.
    run_baseline : callable or None
        ``run_baseline(scenario, model, case) -> RunResult`` for a baseline that is not
        a feedback controller (the LPF: a kinematic trajectory costed on the vehicle).
    """

    name: str
    check_table: Callable[[Scenario, dict], None]
    build: Callable[[Scenario, VehicleModel], Controller] | None = None
    run_baseline: Callable[[Scenario, VehicleModel, DrivingCase], RunResult] | None = None

    @property
    def feedback(self) -> bool:
        """Whether this is a feedback controller run in closed loop on the plant."""
        return self.build is not None


REGISTRY: dict[str, ControllerEntry] = {
    "mpc": ControllerEntry("mpc", _check_mpc_table, build=_build_mpc),
    "pi": ControllerEntry("pi", _check_pi_table, build=_build_pi),
    "lpf": ControllerEntry("lpf", lpf_settings, run_baseline=_run_lpf),
    "eco": ControllerEntry("eco", _check_eco_table, build=_build_eco),
    "acc": ControllerEntry("acc", _check_acc_table, build=_build_acc),
    "sumo_acc": ControllerEntry("sumo_acc", _sumo_acc_settings, run_baseline=_run_sumo_acc),
}
"""The controllers by table name, in the order of :data:`speedmpc.scenarios.scenario.CONTROLLERS`."""
FEEDBACK_CONTROLLERS = tuple(name for name, entry in REGISTRY.items() if entry.feedback)
"""Names of the feedback controllers (those :func:`build_controller` builds)."""


def check_controller_tables(scenario: Scenario) -> None:
    """Check a scenario's controller tables without building the controllers (no tuning, no solver).

    Raises
    ------
    ScenarioFileError
        Naming ``controllers.<name>.<setting>`` for an unknown or invalid setting.
    """
    for name, table in scenario.controllers.items():
        REGISTRY[name].check_table(scenario, table)


def build_controller(scenario: Scenario, model: VehicleModel, name: str) -> Controller:
    """The feedback controller ``name`` (one of :data:`FEEDBACK_CONTROLLERS`) as the scenario configures it.

    The scenario's sample time and comfort limits apply; the MPC's fallback is a PI tuned
    like the scenario's PI. Raises :class:`ScenarioFileError` for a bad setting.
    """
    entry = REGISTRY.get(name)
    if entry is None or entry.build is None:
        raise ValueError(f"build_controller: name = {name!r}: must be one of {list(FEEDBACK_CONTROLLERS)}")
    return entry.build(scenario, model)
