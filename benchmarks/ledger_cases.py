"""The accuracy ledger's cases (see ledger.py): each maps (runner, seed) to a test MAE in mm.

A case is fixed once it is in the committed baseline: change a case's data, flags or seeds only
together with a new baseline (and say why in benchmarks/RESULTS.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
ROBOTS: dict[str, tuple[str, tuple[float, ...]]] = {
    "default": ("default", (5.0, 17.0, 33.0)),
    "wide": (str(ROOT / "benchmarks" / "ledger_robots" / "wide.toml"), (4.0, 12.0, 25.0)),
    "soft": (str(ROOT / "benchmarks" / "ledger_robots" / "soft.toml"), (8.0, 20.0)),
    # rigid platforms (the tool point's position is what the cases score)
    "cogiro": ("cogiro", (17.0, 33.0)),
    "platform4": ("platform4", (17.0,)),
}
REAL_KG = (17, 33)


@dataclass(frozen=True)
class Case:
    """One ledger case: ``run(runner, seed)`` -> per-axis test MAE (mm)."""

    name: str
    run: Callable[[Any, int], float]
    seeds: tuple[int, ...] = (0, 1, 2)
    quick: bool = False
    needs: tuple[str, ...] = ()
    real: bool = False


def _full(r, robot: str, kg: float, seed: int) -> Path:
    """Default fit on the whole 1,200-row pool."""
    return r.fit(f"{robot}_{kg:g}kg_all_s{seed}", [r.sim(robot, kg, "pool")], "--seed", seed)


def scratch(robot: str, kg: float, n: int | None) -> Callable:
    def run(r, seed: int) -> float:
        if n is None:
            model = _full(r, robot, kg, seed)
        else:
            pool = r.sim(robot, kg, "pool")
            model = r.fit(f"{robot}_{kg:g}kg_n{n}_s{seed}", [pool], "--samples", n, "--seed", seed)
        return r.mae(model, r.sim(robot, kg, "test"))

    return run


def warm(robot: str, src_kg: float, kg: float, n: int) -> Callable:
    """A warm start from the default fit of the source payload's whole pool (seed 0)."""

    def run(r, seed: int) -> float:
        src = _full(r, robot, src_kg, 0)
        pool = r.sim(robot, kg, "pool")
        name = f"{robot}_{src_kg:g}to{kg:g}kg_n{n}_s{seed}"
        model = r.fit(name, [pool], "--init", src, "--samples", n, "--seed", seed)
        return r.mae(model, r.sim(robot, kg, "test"))

    return run


def physics(robot: str, kg: float, n: int) -> Callable:
    """identify on n rows (frame none, no CV), then ``fit --physics`` on the same rows."""

    def run(r, seed: int) -> float:
        pool = r.sim(robot, kg, "pool")
        flags = ("--samples", n, "--seed", seed)
        name = f"{robot}_{kg:g}kg_physics_n{n}_s{seed}"
        config = ROBOTS[robot][0]
        toml = r.identify(name, pool, config, *flags, "--folds", 0, "--frame", "none")
        model = r.fit(name, [pool], "--physics", toml, *flags)
        return r.mae(model, r.sim(robot, kg, "test"))

    return run


def aware_zero_shot(robot: str, kgs: tuple[float, float], test_kg: float, n: int) -> Callable:
    """A payload-aware fit on n rows of two payloads, scored on a payload between them."""

    def run(r, seed: int) -> float:
        files = [r.sim(robot, kg, "pool") for kg in kgs]
        name = f"{robot}_aware_{kgs[0]:g}+{kgs[1]:g}kg_n{n}_s{seed}"
        model = r.fit(name, files, "--samples", n, "--seed", seed)
        return r.mae(model, r.sim(robot, test_kg, "test"))

    return run


def aware_warm(robot: str, kgs: tuple[float, float], kg: float, n: int) -> Callable:
    """A warm start from a payload-aware fit of two whole pools (seed 0) on n rows of ``kg``."""

    def run(r, seed: int) -> float:
        files = [r.sim(robot, k, "pool") for k in kgs]
        src = r.fit(f"{robot}_aware_{kgs[0]:g}+{kgs[1]:g}kg_all_s0", files, "--seed", 0)
        pool = r.sim(robot, kg, "pool")
        name = f"{robot}_aware_to{kg:g}kg_n{n}_s{seed}"
        model = r.fit(name, [pool], "--init", src, "--samples", n, "--seed", seed)
        return r.mae(model, r.sim(robot, kg, "test"))

    return run


def real_full(kg: int) -> Callable:
    """Default fit on a 711-row training split of a real file (split seed = seed)."""

    def run(r, split: int) -> float:
        train, test = r.real(kg, split)
        model = r.fit(f"real_{kg}kg_split{split}", [train], "--seed", 0)
        return r.mae(model, test)

    return run


def real_scratch(kg: int, n: int) -> Callable:
    def run(r, split: int) -> float:
        train, test = r.real(kg, split)
        model = r.fit(f"real_{kg}kg_split{split}_n{n}", [train], "--samples", n, "--seed", split)
        return r.mae(model, test)

    return run


def real_warm(n: int) -> Callable:
    """17 kg (all 1,185 rows, seed 0) -> n rows of a 33 kg training split (split = seed)."""

    def run(r, split: int) -> float:
        src = r.fit("real_17kg_all", [r.real(17, None)], "--seed", 0)
        train, test = r.real(33, split)
        name = f"real_17to33kg_split{split}_n{n}"
        model = r.fit(name, [train], "--init", src, "--samples", n, "--seed", split)
        return r.mae(model, test)

    return run


def real_physics(kg: int, n: int) -> Callable:
    """A new robot from n rows of a real training split (split = seed), as the README's
    workflow runs it: ``identify`` with its default flags (5-fold CV, tracker frame fitted),
    then ``fit --physics`` on the same rows."""

    def run(r, split: int) -> float:
        train, test = r.real(kg, split)
        name = f"real_{kg}kg_split{split}_physics_n{n}"
        flags = ("--samples", n, "--seed", split)
        toml = r.identify(name, train, "default", *flags)
        model = r.fit(name, [train], "--physics", toml, *flags)
        return r.mae(model, test)

    return run


AWARE, PHYS = ("files",), ("physics", "identify")
CASES: tuple[Case, ...] = (
    # the default robot
    Case("default 33kg scratch n=10", scratch("default", 33, 10)),
    Case("default 33kg scratch n=20", scratch("default", 33, 20)),
    Case("default 33kg scratch n=50", scratch("default", 33, 50)),
    Case("default 33kg n=200", scratch("default", 33, 200), seeds=(0, 1)),
    Case("default 33kg n=1200", scratch("default", 33, None), seeds=(0, 1)),
    Case("default 17->33kg warm n=20", warm("default", 17, 33, 20), quick=True),
    Case("default 33->5kg warm n=20", warm("default", 33, 5, 20)),
    Case(
        "default 5+33kg aware zero-shot 17kg",
        aware_zero_shot("default", (5, 33), 17, 400),
        seeds=(0, 1),
        needs=AWARE,
    ),
    # a wider, sagging robot with larger errors
    Case("wide 25kg n=1200", scratch("wide", 25, None), seeds=(0, 1), quick=True),
    Case("wide 25kg scratch n=30", scratch("wide", 25, 30)),
    Case("wide 12->25kg warm n=20", warm("wide", 12, 25, 20)),
    Case("wide 12->25kg warm n=30", warm("wide", 12, 25, 30), quick=True),
    Case("wide 25->4kg warm n=10", warm("wide", 25, 4, 10)),
    Case("wide 25->4kg warm n=50", warm("wide", 25, 4, 50)),
    Case("wide 25kg physics n=30", physics("wide", 25, 30), needs=PHYS),
    Case("wide 4+12kg aware warm 25kg n=20", aware_warm("wide", (4, 12), 25, 20), needs=AWARE),
    Case(
        "wide 4+25kg aware zero-shot 12kg",
        aware_zero_shot("wide", (4, 25), 12, 400),
        seeds=(0, 1),
        needs=AWARE,
    ),
    # soft straight cables, pulley-aware controller
    Case("soft 20kg scratch n=20", scratch("soft", 20, 20)),
    Case("soft 20kg n=200", scratch("soft", 20, 200), seeds=(0, 1)),
    Case("soft 8->20kg warm n=20", warm("soft", 8, 20, 20)),
    # rigid platforms: CoGiRo (8 cables) and a 4-cable platform tilted by its statics
    Case("cogiro 17kg n=1200", scratch("cogiro", 17, None), seeds=(0, 1)),
    Case("cogiro 17kg scratch n=30", scratch("cogiro", 17, 30)),
    Case("cogiro 17->33kg warm n=20", warm("cogiro", 17, 33, 20)),
    Case("cogiro 17kg physics n=30", physics("cogiro", 17, 30), needs=PHYS),
    Case("platform4 17kg physics n=30", physics("platform4", 17, 30), needs=PHYS),
    # the paper's real robot (tracker frame registered per file, rigid)
    Case("real 33kg n=711", real_full(33), real=True, quick=True),
    Case("real 33kg scratch n=50", real_scratch(33, 50), real=True),
    Case("real 17->33kg warm n=20", real_warm(20), seeds=(0, 1, 2, 3, 4), real=True, quick=True),
    Case("real 33kg physics n=30", real_physics(33, 30), real=True, needs=PHYS),
)
