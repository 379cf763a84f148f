"""Gear logic: one throttle-dependent shift schedule with hysteresis, in two forms.

The schedule gives, at throttle ``u`` in [0, 1], an upshift engine speed
``up(u) = up0 + u (up1 - up0)`` and a downshift engine speed ``down(u)`` likewise.
Because the file loader checks ``down(u) < up(u) * min(i_{k+1}/i_k)`` (``i_k`` the overall
ratio of gear ``k``, gearbox ratio times that gear's final drive), an upshift never lands
below the downshift threshold of the new gear, so shifts cannot chatter.

* :class:`Gearbox` is the *discrete* gear state of the simulated plant: it shifts between
  integration steps, one gear at a time, keeps a minimum time in gear, and reduces the
  transmitted torque for the shift duration. A fixed-gear mode never shifts.
* :func:`smooth_gear` is the *smooth symbolic* form for optimisation: the overall ratio as a
  sum of tanh steps centred in each hysteresis band. Away from the bands it equals the
  discrete ratio (to 7e-4 of a ratio step at the band edges, far less beyond). Anchored at
  the engaged gear, the steps move to the band edges the discrete gearbox shifts at, which
  is the form a controller uses to predict the plant.

Gears below ``launch.start_gear`` are never selected: the vehicle starts and stops in it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from speedmpc.models.params import VehicleParams
from speedmpc.models.smoothing import smooth_step

UPSHIFT_RESERVE = 1.3
"""Power reserve the next gear must offer before the gearbox upshifts (anti-hunting)."""
BAND_SHARPNESS = 8.0
"""Hysteresis band width / tanh width of the smooth gear logic."""


def shift_speeds(params: VehicleParams, throttle):
    """Upshift and downshift engine speeds [rad/s] at a throttle (numbers or CasADi)."""
    s = params.shifting
    up = s.upshift_speed[0] + throttle * (s.upshift_speed[1] - s.upshift_speed[0])
    down = s.downshift_speed[0] + throttle * (s.downshift_speed[1] - s.downshift_speed[0])
    return up, down


def gearbox_input_speed(params: VehicleParams, speed, gear: int):
    """Speed of the gearbox input shaft [rad/s] in a gear (1-based) at a road speed [m/s]."""
    return speed * params.driveline.overall_ratios[gear - 1] / params.tyres.radius


def scheduled_shifts(
    params: VehicleParams, gear: int, speeds, throttles, full_load: Callable[[np.ndarray], np.ndarray] | None = None
) -> np.ndarray:
    """The shift the schedule makes from ``gear`` (1-based) at road speeds [m/s] and throttles [-] (arrays
    alike in shape) once a shift is allowed: ``+1``, ``-1`` or ``0`` each.

    Up above the upshift speed (with ``full_load``, the full-load torque [N·m] at engine speeds [rad/s],
    only if the next gear passes :class:`Gearbox`'s anti-hunting check), else down below the downshift
    speed; never past the top gear or below the start gear.
    """
    speeds, throttles = np.broadcast_arrays(np.asarray(speeds, dtype=float), np.asarray(throttles, dtype=float))
    up, down = shift_speeds(params, throttles)
    engine = gearbox_input_speed(params, speeds, gear)
    upshift = (engine > up) & (gear < params.n_gears)
    if full_load is not None and upshift.any():
        after = gearbox_input_speed(params, speeds, gear + 1)
        power = throttles * full_load(engine) * engine
        available = full_load(after) * after
        with np.errstate(divide="ignore", invalid="ignore"):
            needed = np.where(available > 0, np.minimum(1.0, UPSHIFT_RESERVE * power / available), 1.0)
        upshift &= after > shift_speeds(params, needed)[1]
    downshift = ~upshift & (engine < down) & (gear > params.launch.start_gear)
    return upshift.astype(int) - downshift.astype(int)


def band_speeds(params: VehicleParams, throttle):
    """Road speeds [m/s] that bound each shift band ``k -> k+1``.

    Returns
    -------
    list of (float, float)
        ``(v_down, v_up)`` for each pair of gears from ``start_gear``: above ``v_up`` gear
        ``k`` upshifts, below ``v_down`` gear ``k+1`` downshifts.
    """
    ratios = params.driveline.overall_ratios
    up, down = shift_speeds(params, throttle)
    r = params.tyres.radius
    bands = []
    for k in range(params.launch.start_gear, params.n_gears):
        v_up = up * r / ratios[k - 1]
        v_down = down * r / ratios[k]
        bands.append((v_down, v_up))
    return bands


def smooth_gear(params: VehicleParams, speed, throttle, engaged_gear=None, min_width: float = 0.0):
    """Smooth overall ratio and (fractional) gear number at a road speed and throttle.

    Parameters
    ----------
    params : VehicleParams
    speed, throttle : casadi.SX or float
        Road speed [m/s] and the throttle the shift speeds are taken at.
    engaged_gear : casadi.SX or int, optional
        Without it each step sits at the centre of its hysteresis band (the gear the
        schedule holds in steady driving). With it the logic is anchored at the engaged
        gear, as the discrete gearbox is: steps above it sit at their upshift speeds, steps
        below it at their downshift speeds, so the engaged gear is kept over its whole
        hysteresis range (use this form to predict the plant).
    min_width : float
        Smallest tanh width as a share of the step's speed: narrow hysteresis bands (the
        truck's) otherwise give near-discontinuous ratios that Newton-type solvers stall on.

    Returns
    -------
    ratio, gear
        The blended overall ratio (gearbox times final drive) and the blended 1-based gear number.
    """
    ratios = params.driveline.overall_ratios
    k0 = params.launch.start_gear
    ratio = ratios[k0 - 1]
    gear = float(k0)
    for j, (v_down, v_up) in enumerate(band_speeds(params, throttle)):
        k = k0 + j
        if engaged_gear is None:
            centre = 0.5 * (v_down + v_up)
        else:
            centre = ca.if_else(engaged_gear <= k, v_up, v_down)
        width = ca.fmax((v_up - v_down) / BAND_SHARPNESS, min_width * 0.5 * (v_up + v_down))
        step = smooth_step((speed - centre) * (2.0 / width))  # (1 + tanh((speed - centre) / width)) / 2
        ratio = ratio + (ratios[k] - ratios[k - 1]) * step
        gear = gear + step
    return ratio, gear


def schedule_gear(params: VehicleParams, speed: float, throttle: float) -> int:
    """The gear the schedule holds in steady driving at a speed: the band-centre choice."""
    gear = params.launch.start_gear
    for v_down, v_up in band_speeds(params, throttle):
        if speed > 0.5 * (v_down + v_up):
            gear += 1
    return gear


@dataclass
class Gearbox:
    """Discrete gear state of the simulated plant (mutable, one per simulation).

    Parameters
    ----------
    params : VehicleParams
    gear : int
        Initial gear (1-based).
    fixed : bool
        Never shift (fixed-gear mode).
    full_load : callable, optional
        Full-load engine torque [N·m] at an engine speed [rad/s]. With it, an upshift is
        made only if the next gear can deliver the engine power of the moment with
        :data:`UPSHIFT_RESERVE` to spare without falling below its own downshift speed
        (a transmission controller's anti-hunting rule: without it, a throttle that holds
        speed in the lower gear just under the upshift line makes the gearbox hunt).
    """

    params: VehicleParams
    gear: int
    fixed: bool = False
    full_load: Callable[[float], float] | None = None
    time_in_gear: float = np.inf
    shift_remaining: float = 0.0

    def __post_init__(self):
        n = self.params.n_gears
        if not 1 <= self.gear <= n:
            raise ValueError(f"Gearbox: gear = {self.gear}: must be an integer in 1..{n}")

    @property
    def ratio(self) -> float:
        """Overall ratio of the engaged gear (gearbox times final drive): the model's ``overall_ratio`` input."""
        return self.params.driveline.overall_ratios[self.gear - 1]

    @property
    def shift_factor(self) -> float:
        """Share of the drive torque transmitted now (reduced while a shift is under way)."""
        return self.params.shifting.shift_torque_factor if self.shift_remaining > 0 else 1.0

    def update(self, speed: float, throttle: float, dt: float) -> None:
        """Advance the shift logic by one step of ``dt`` seconds at a road speed and throttle."""
        self.time_in_gear += dt
        self.shift_remaining = max(0.0, self.shift_remaining - dt)
        if self.fixed or self.shift_remaining > 0:
            return
        if self.time_in_gear < self.params.shifting.min_time_in_gear:
            return
        up, down = shift_speeds(self.params, throttle)
        engine = gearbox_input_speed(self.params, speed, self.gear)
        if engine > up and self.gear < self.params.n_gears and self._next_gear_holds(speed, throttle, engine):
            self._shift(+1)
        elif engine < down and self.gear > self.params.launch.start_gear:
            self._shift(-1)

    def replay(self, speeds, throttles, dt: float) -> tuple[int, bool]:
        """Advance by consecutive steps up to the first that changes gear or shift factor.

        The same as calling :meth:`update` with ``speeds[i]``, ``throttles[i]`` and ``dt`` for
        ``i = 0, 1, ...`` and stopping after the first call that changes the gear or the shift
        factor, but with the steps without a change evaluated at once (NumPy). The
        comparisons see the same numbers the step-by-step updates would: times accumulate in
        the same order, and the step that changes is made by :meth:`update` itself.

        Parameters
        ----------
        speeds, throttles : array_like
            Road speed [m/s] and throttle [-] of each step (finite; a throttle may be one number).
        dt : float
            Step length [s].

        Returns
        -------
        steps : int
            Updates made (``len(speeds)`` if none changed anything).
        changed : bool
            Whether the last of them changed the gear or the shift factor.
        """
        speeds = np.asarray(speeds, dtype=float)
        m = len(speeds)
        if m == 0:
            return 0, False
        throttles = np.broadcast_to(np.asarray(throttles, dtype=float), (m,))
        dts = np.full(m, dt)
        times = np.add.accumulate(np.concatenate([[self.time_in_gear], dts]))[1:]  # sequential, as update's +=
        left = np.subtract.accumulate(np.concatenate([[self.shift_remaining], dts]))[1:]
        remaining = np.where(left > 0, left, 0.0)  # max(0, r - dt) step by step: once 0 it stays 0
        factors = np.where(remaining > 0, self.params.shifting.shift_torque_factor, 1.0)
        event = factors != self.shift_factor
        if not self.fixed:
            free = ~(remaining > 0) & ~(times < self.params.shifting.min_time_in_gear)  # update's early returns
            event |= self._shifts(speeds, throttles, free)
        if not event.any():
            self.time_in_gear, self.shift_remaining = float(times[-1]), float(remaining[-1])
            return m, False
        first = int(np.argmax(event))
        if first:
            self.time_in_gear, self.shift_remaining = float(times[first - 1]), float(remaining[first - 1])
        self.update(float(speeds[first]), float(throttles[first]), dt)
        return first + 1, True

    def quiet_steps(self, dt: float) -> int:
        """How many coming updates of ``dt`` seconds change nothing whatever the speed and throttle.

        While a shift is under way: the updates before its torque interruption ends. Otherwise:
        those before the minimum time in gear is reached (none in fixed-gear mode, where
        nothing ever changes). Computed from the remaining times, so a chunk can be sized to
        reach the first update that may change something; :meth:`replay` still decides.
        """
        if self.shift_remaining > 0:
            return math.ceil(self.shift_remaining / dt) - 1
        left = self.params.shifting.min_time_in_gear - self.time_in_gear
        if self.fixed or not left > 0:
            return 0
        return math.ceil(left / dt) - 1

    def _shifts(self, speeds: np.ndarray, throttles: np.ndarray, free: np.ndarray) -> np.ndarray:
        """Which of the steps :meth:`update` would shift at, where ``free`` allows a shift (vectorised)."""
        return free & (scheduled_shifts(self.params, self.gear, speeds, throttles, self.full_load) != 0)

    def _next_gear_holds(self, speed: float, throttle: float, engine: float) -> bool:
        if self.full_load is None:
            return True
        after = gearbox_input_speed(self.params, speed, self.gear + 1)
        power = throttle * self.full_load(engine) * engine
        available = self.full_load(after) * after
        needed = min(1.0, UPSHIFT_RESERVE * power / available) if available > 0 else 1.0
        return after > shift_speeds(self.params, needed)[1]

    def _shift(self, direction: int) -> None:
        self.gear += direction
        self.time_in_gear = 0.0
        self.shift_remaining = self.params.shifting.shift_duration
