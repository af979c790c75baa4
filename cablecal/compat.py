"""The jax / flax versions cablecal is tested with, and the start-up check that refuses others.

Each jax line needs its own flax. ``flax.nnx`` is built on jax's experimental hijax API, which
jax 0.11 rewrote (``HiPrimitive`` became ``HiPrim``; ``MutableHiType``, ``AvalQDD`` and
``AvalMutableQDD`` are gone). So flax 0.12.8, the last flax release for jax 0.10, fails at
``from flax import nnx`` under jax 0.11 (AttributeError: ... no attribute 'HiPrimitive'), while
flax 0.12.9+ requires jax >= 0.11.1 and Python >= 3.12. pip cannot see the clash, because flax
0.12.8 declares only ``jax>=0.10.0``; :func:`check_versions` catches it before any command
runs.

cablecal uses only flax APIs that are the same in all of these releases (``nnx.Module``,
``nnx.Linear``, ``nnx.List``, ``nnx.Rngs``, ``nnx.split``/``merge``, ``nnx.to_pure_dict``/
``replace_by_pure_dict``, ``flax.struct``, ``flax.serialization``), so no code differs between
the lines. The same fit gave bit-identical weights, metrics and tables with flax 0.12.8 and
0.12.12 on jax 0.11.2.

Only the pairs in :data:`SUPPORTED` have run the test suite. ``CABLECAL_ALLOW_UNTESTED=1``
skips the check (for trying a newer jax); nothing else changes then.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from importlib import metadata

from cablecal.errors import CablecalError

__all__ = [
    "ALLOW_ENV",
    "JAX_PIN",
    "SUPPORTED",
    "VersionLine",
    "check_versions",
    "installed_versions",
    "version_problem",
]

ALLOW_ENV = "CABLECAL_ALLOW_UNTESTED"
"""Set to 1 to run with a jax / flax pair outside :data:`SUPPORTED`."""


@dataclass(frozen=True)
class VersionLine:
    """A tested jax range and the flax range that goes with it (both inclusive)."""

    jax: tuple[str, str]
    flax: tuple[str, str]

    @staticmethod
    def _span(lo: str, hi: str) -> str:
        return lo if lo == hi else f"{lo}-{hi}"

    def describe(self) -> str:
        return f"jax {self._span(*self.jax)} + flax {self._span(*self.flax)}"

    def flax_pin(self) -> str:
        lo, hi = self.flax
        return f"flax=={lo}" if lo == hi else f"flax>={lo},<={hi}"


SUPPORTED: tuple[VersionLine, ...] = (
    VersionLine(jax=("0.10.2", "0.10.2"), flax=("0.12.8", "0.12.8")),
    VersionLine(jax=("0.11.1", "0.11.2"), flax=("0.12.9", "0.12.12")),
)
"""Every pair here has run the whole test suite; keep in step with ``pyproject.toml``."""

JAX_PIN = "jax>=0.10.2,<0.12,!=0.11.0"
"""The jax requirement of ``pyproject.toml`` (the union of the jax ranges above)."""


def _release(version: str) -> tuple[int, ...]:
    """``"0.11.2"`` -> (0, 11, 2); pre-release / dev / local suffixes are ignored."""
    m = re.match(r"\d+(?:\.\d+)*", version.strip())
    if not m:
        return ()
    parts = [int(p) for p in m.group(0).split(".")]
    while len(parts) > 1 and parts[-1] == 0:
        parts.pop()
    return tuple(parts)


def _within(version: str, span: tuple[str, str]) -> bool:
    return _release(span[0]) <= _release(version) <= _release(span[1])


def installed_versions() -> dict[str, str | None]:
    """The installed jax and flax versions (None if missing), read without importing them."""
    found: dict[str, str | None] = {}
    for name in ("jax", "flax"):
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def version_problem(jax: str | None, flax: str | None) -> str | None:
    """One line that names the versions, the supported pairs and the fix; None if supported."""
    supported = "; ".join(line.describe() for line in SUPPORTED)
    if jax is None or flax is None:
        missing = " and ".join(n for n, v in (("jax", jax), ("flax", flax)) if v is None)
        return f"{missing} not installed (cablecal runs with {supported}); fix: pip install -e ."
    line = next((ln for ln in SUPPORTED if _within(jax, ln.jax)), None)
    if line is not None and _within(flax, line.flax):
        return None
    head = f"jax {jax} with flax {flax} is not a tested pair (cablecal runs with {supported})"
    if line is not None:
        fix = f"pip install '{line.flax_pin()}'"
    else:
        fix = (
            f"pip install '{JAX_PIN}' 'flax>=0.12.8,<=0.12.12' (pip picks the matching flax), "
            f"or {ALLOW_ENV}=1 to try this jax untested"
        )
    return f"{head}; fix: {fix}"


def check_versions() -> None:
    """Refuse an untested jax / flax pair before anything imports them.

    Raises:
      CablecalError: the installed pair is not in :data:`SUPPORTED` (and ``CABLECAL_ALLOW_UNTESTED``
        is not 1); the message is one line with the versions and the pip command that fixes it.
    """
    if os.environ.get(ALLOW_ENV, "").strip() == "1":
        return
    problem = version_problem(**installed_versions())
    if problem is not None:
        raise CablecalError(problem)
