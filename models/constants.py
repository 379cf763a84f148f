"""Physical constants (SI units)."""

GRAVITY = 9.81
"""Standard gravity [m/s²] (the thesis used 9.82165)."""

AIR_DENSITY = 1.225
"""Air density at sea level, 15 °C [kg/m³]."""

RPM = 2.0 * 3.141592653589793 / 60.0
"""One revolution per minute in rad/s: multiply rpm by this at file boundaries."""

KMH = 1.0 / 3.6
"""One km/h in m/s: multiply km/h by this at file and display boundaries."""
