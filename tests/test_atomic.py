"""Atomic directory replacement survives a process killed inside the replace."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cablecal.atomic import atomic_directory, recover_directory

ROOT = Path(__file__).resolve().parents[1]


def _make(dest: Path, text: str) -> None:
    with atomic_directory(dest) as tmp:
        (tmp / "model.json").write_text(text)


def _die_inside_replace(dest: Path, *, exchange: bool) -> int:
    """Replace ``dest`` in a child process that is killed (os._exit) inside the replace."""
    code = textwrap.dedent(
        f"""
        import os, sys
        from pathlib import Path
        import cablecal.atomic as atomic
        real_replace = os.replace
        if {exchange!r}:
            atomic.shutil.rmtree = lambda *a, **k: os._exit(9)   # right after the exchange
        else:
            atomic._exchange = lambda a, b: False                 # the two-rename fallback
            calls = []
            def replace(a, b):
                real_replace(a, b)
                calls.append(a)
                if len(calls) == 1:
                    os._exit(9)                                   # old moved away, new not in
            atomic.os.replace = replace
        with atomic.atomic_directory(Path({str(dest)!r})) as tmp:
            (tmp / "model.json").write_text("new")
        """
    )
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-c", code], env=env, timeout=120).returncode


@pytest.mark.fast
def test_killed_after_the_exchange_leaves_the_new_directory(tmp_path):
    dest = tmp_path / "m"
    _make(dest, "old")
    assert _die_inside_replace(dest, exchange=True) == 9
    assert (dest / "model.json").read_text() == "new"
    assert len(list(tmp_path.iterdir())) == 2  # the old copy is still lying about
    recover_directory(dest)
    assert [p.name for p in tmp_path.iterdir()] == ["m"]


@pytest.mark.fast
def test_killed_between_the_two_renames_is_recovered(tmp_path):
    from cablecal.models.modeldir import read_model_json

    dest = tmp_path / "m"
    _make(dest, '{"format": "cablecal-model/1"}')
    assert _die_inside_replace(dest, exchange=False) == 9
    assert not dest.exists()  # the window: only the hidden old copy and the new temp exist
    assert read_model_json(dest)["format"] == "cablecal-model/1"  # loading repairs it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]
    _make(dest, "newer")
    assert (dest / "model.json").read_text() == "newer"


@pytest.mark.fast
def test_failure_while_filling_keeps_the_old_directory(tmp_path):
    dest = tmp_path / "m"
    _make(dest, "old")
    try:
        with atomic_directory(dest) as tmp:
            (tmp / "model.json").write_text("half")
            raise RuntimeError("boom")
    except RuntimeError:
        pass
    assert (dest / "model.json").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["m"]
