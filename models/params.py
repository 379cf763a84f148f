"""Vehicle parameters: frozen, SI-unit dataclasses grouped by physical concept.

These objects are built by :func:`speedmpc.models.vehicle_file.load_vehicle` from a vehicle file,
which validates every field and the cross-field rules
(:func:`speedmpc.models.vehicle_file.consistency_problem`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class Provenance:
    """Where one file parameter comes from.

    Attributes
    ----------
    source : str
        Citation or reasoning for the value.
    basis : str
        One of ``thesis``, ``datasheet``, ``physical`` (replaces an implausible thesis
        value), ``assumed``, ``reconstructed``, ``calibrated``, ``derived``.
    thesis_value : object or None
        The thesis's value where this one replaces it.
    allowed_range : tuple of float or None
        Documented physical range, in file units; calibrated values must lie inside.
    """

    source: str
    basis: str
    thesis_value: object = None
    allowed_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class Body:
    """Mass and road-load coefficients of the vehicle body."""

    mass: float
    """Vehicle mass without payload [kg]."""
    frontal_area: float
    """Frontal area A [m²]."""
    drag_coefficient: float
    """Aerodynamic drag coefficient C_d [-]."""
    rolling_coefficient: float
    """Rolling-resistance coefficient C_r [-]."""
    wheelbase: float
    """Axle-to-axle distance [m], for load transfer."""
    cg_height: float
    """Height of the centre of gravity [m], for load transfer."""


@dataclass(frozen=True)
class Tyres:
    """Tyre-road contact and wheel inertia."""

    radius: float
    """Static loaded radius r [m]."""
    friction_coefficient: float
    """Peak tyre-road friction μ [-]: a traction limit, not a resistance."""
    wheel_inertia: float
    """Sum of the inertias of all wheels [kg·m²]."""
    driven_axle: str
    """``all``, ``rear`` or ``front``."""
    driven_load_fraction: float
    """Static share of the weight on the driven wheels [-] (1 for all-wheel drive)."""
    undriven_inertia_fraction: float | None = None
    """Share of ``wheel_inertia`` in the undriven wheels [-]; ``None``: 0 with all-wheel drive,
    else 0.5 (two alike axles, one driven). See :attr:`undriven_inertia_share`."""

    @property
    def undriven_inertia_share(self) -> float:
        """Share of the wheel inertia in the undriven wheels [-]: the given one, else the default."""
        if self.undriven_inertia_fraction is not None:
            return self.undriven_inertia_fraction
        return 0.0 if self.driven_axle == "all" else 0.5


@dataclass(frozen=True)
class Driveline:
    """Gearbox, final drive and their losses."""

    gear_ratios: tuple[float, ...]
    """Gearbox ratios i_g, first gear first, strictly decreasing [-]."""
    final_drive: float | tuple[float, ...]
    """Final-drive ratio i_f [-]: one for all gears, or one per gear (a dual-clutch gearbox's
    two output shafts give two final drives)."""
    efficiency: float
    """Driveline efficiency η in (0, 1] [-]."""
    engine_inertia: float
    """Engine (flywheel) inertia [kg·m²]."""

    @property
    def final_drives(self) -> tuple[float, ...]:
        """The final-drive ratio of each gear, first gear first [-]."""
        if isinstance(self.final_drive, tuple):
            return self.final_drive
        return (self.final_drive,) * len(self.gear_ratios)

    @property
    def overall_ratios(self) -> tuple[float, ...]:
        """Overall ratio ``i_g i_f`` of each gear, engine speed over wheel speed, first gear first [-]."""
        return tuple(g * f for g, f in zip(self.gear_ratios, self.final_drives))


@dataclass(frozen=True)
class Engine:
    """Full-load torque curve, friction and torque build-up of the engine."""

    curve_speeds: tuple[float, ...]
    """Dyno-point engine speeds [rad/s], strictly increasing, last one the cut-off."""
    curve_torques: tuple[float, ...]
    """Full-load torque at ``curve_speeds`` [N·m], non-negative, 0 at the cut-off."""
    max_fit_deviation: float
    """Largest allowed deviation of the smoothed curve from the points [N·m]."""
    idle_speed: float
    """Idle speed [rad/s]: the engine never runs slower."""
    cutoff_speed: float
    """Cut-off (rev-limiter) speed [rad/s]: no torque above it."""
    friction_torque_idle: float
    """Engine drag torque at closed throttle, at idle [N·m]."""
    friction_torque_cutoff: float
    """Engine drag torque at closed throttle, at the cut-off speed [N·m]."""
    torque_time_constant: float
    """First-order time constant of the torque build-up (turbo lag) [s]."""
    reconstructed_from_speed: float | None = None
    """Points at or above this speed [rad/s] are reconstructed, not measured; ``None``: the
    file singles out no point (the curve's own ``basis`` applies to all)."""


@dataclass(frozen=True)
class Launch:
    """How the vehicle starts from standstill (engine speed floored at idle)."""

    device: str
    """``torque_converter`` or ``clutch``."""
    launch_speed: float
    """Engine speed held while the launch device slips, at full throttle [rad/s]."""
    speed_ratio: tuple[float, ...] = ()
    """Torque-converter speed ratios (turbine/pump) [-] (torque converter only)."""
    torque_ratio: tuple[float, ...] = ()
    """Torque-converter torque ratios at ``speed_ratio`` [-] (torque converter only)."""
    start_gear: int = 1
    """Gear engaged at standstill (1-based)."""


@dataclass(frozen=True)
class Shifting:
    """Throttle-dependent shift schedule with hysteresis, and the shift process."""

    upshift_speed: tuple[float, float]
    """Engine speed that triggers an upshift at 0 and at full throttle [rad/s]."""
    downshift_speed: tuple[float, float]
    """Engine speed that triggers a downshift at 0 and at full throttle [rad/s]."""
    shift_duration: float
    """Time during which traction is reduced at a shift [s]."""
    shift_torque_factor: float
    """Share of the engine torque demand kept during a shift [-] (0: interruption)."""
    min_time_in_gear: float
    """Shortest time between two shifts [s]."""


@dataclass(frozen=True)
class Brakes:
    """Service brakes."""

    max_force: float
    """Brake force at full pedal [N], before the tyre-friction limit."""


FUEL_MODELS = ("willans", "bsfc_map")
"""Values of :attr:`Fuel.model`: the Willans line, or the BSFC map (:mod:`speedmpc.models.fuel_map`)."""


@dataclass(frozen=True)
class Fuel:
    """The fuel model: a Willans line (fuel power = indicated power / indicated efficiency, plus idle),
    or a brake-specific fuel consumption map."""

    lower_heating_value: float
    """Lower heating value of the fuel [J/kg]."""
    density: float
    """Fuel density [kg/m³]."""
    indicated_efficiency: float
    """Indicated efficiency of the engine [-]."""
    idle_fuel_rate: float
    """Fuel mass flow at idle [kg/s] (always burnt; overrun fuel cut is not modelled)."""
    model: str = "willans"
    """``"willans"`` (the line above) or ``"bsfc_map"`` (:mod:`speedmpc.models.fuel_map`)."""
    bsfc_speeds: tuple[float, ...] | None = None
    """Engine speeds [rad/s] of the BSFC map's rows, increasing."""
    bsfc_torques: tuple[float, ...] | None = None
    """Brake torques [N·m] of the BSFC map's columns, increasing, all > 0."""
    bsfc: tuple[tuple[float, ...], ...] | None = None
    """Brake-specific fuel consumption [kg/J], one row per speed, one column per torque."""


@dataclass(frozen=True)
class VehicleParams:
    """All parameters of one vehicle, SI units, with the provenance of each file field."""

    name: str
    description: str
    body: Body
    tyres: Tyres
    driveline: Driveline
    engine: Engine
    launch: Launch
    shifting: Shifting
    brakes: Brakes
    fuel: Fuel
    source_file: str = ""
    calibrated_to: tuple[str, ...] = ()
    """Validation figures that calibrated parameters were fitted to (all other rows are checks)."""
    calibration_command: str = ""
    """The command that reproduces the calibration."""
    provenance: Mapping[str, Provenance] = field(default_factory=dict, compare=False, repr=False)

    @property
    def n_gears(self) -> int:
        """Number of forward gears."""
        return len(self.driveline.gear_ratios)

    def with_changes(self, **sections) -> VehicleParams:
        """Return a copy with whole sections or fields of sections replaced.

        Parameters
        ----------
        **sections
            ``section=dict(field=value, ...)`` or ``section=<dataclass>``,
            e.g. ``with_changes(body={"rolling_coefficient": 0.012})``.
        """
        updates = {}
        for name, change in sections.items():
            current = getattr(self, name)
            updates[name] = replace(current, **change) if isinstance(change, Mapping) else change
        return replace(self, **updates)
