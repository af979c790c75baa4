"""cablecal: calibration of cable-driven parallel robots.

Simulates the robot in batch with MuJoCo MJX, learns an error compensator with JAX (from scratch
or warm-started from another payload or from simulation), compares it with a linear baseline and
exports correction tables for the winch controller.

Units: metres in every array and file, robot frame, z up; errors are reported in mm.
Sign convention: ``error = target - measured``.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
