"""cablecal: calibration of cable-driven parallel robots.

Simulates the robot in batch with MuJoCo MJX, learns an error compensator with JAX (from scratch
or warm-started from another payload or from simulation), compares it with a linear baseline and
exports correction tables for the winch controller.

Units: metres in every array and file, robot frame, z up; errors are reported in mm.
Sign convention: ``error = target - measured``.

The workflow functions below are the library behind each CLI command (one call each); they are
imported on first use, so ``import cablecal`` stays light (JAX starts only when needed)::

    import cablecal
    robot = cablecal.load_robot("default")
    report = cablecal.fit_model(cablecal.read_dataset("sim_17kg.csv"), out_dir="models/m17")
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.2.0"
"""The release (semantic versioning); pyproject.toml reads it, CHANGELOG.md says what changed."""

_WORKFLOW = {
    "load_robot": "cablecal.sim.config",
    "simulate_datasets": "cablecal.sim.simulate",
    "read_dataset": "cablecal.data.dataset",
    "write_dataset": "cablecal.data.dataset",
    "import_file": "cablecal.data.importing",
    "identify_robot": "cablecal.identify.run",
    "plan_poses": "cablecal.identify.plan",
    "FitOptions": "cablecal.learn.options",
    "fit_model": "cablecal.learn.fit",
    "fit_files": "cablecal.learn.fit",
    "train_model": "cablecal.learn.fit",
    "load_compensator": "cablecal.models.modeldir",
    "load_prior": "cablecal.models.prior",
    "ErrorModel": "cablecal.models.protocol",
    "Sum": "cablecal.models.compose",
    "evaluate_model": "cablecal.deploy.evaluate",
    "learning_curve": "cablecal.learn.curve",
    "curve_files": "cablecal.learn.curve",
    "export_table": "cablecal.deploy.export",
    "verify_table": "cablecal.deploy.verify",
    "summarize": "cablecal.deploy.summary",
    "write_report": "cablecal.report.build",
}

__all__ = ["__version__", *_WORKFLOW]


def __getattr__(name: str) -> Any:
    if name in _WORKFLOW:
        from cablecal.precision import use_full_precision

        use_full_precision()  # full float32 products on a GPU too (cablecal.precision)
        return getattr(importlib.import_module(_WORKFLOW[name]), name)
    raise AttributeError(f"module 'cablecal' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
