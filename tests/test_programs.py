"""Stored traced programs (cablecal.programs): the same results as jit, loaded instead of traced
by a later process, rebuilt when the file is bad, keyed by shapes and values, off with the
cache."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cablecal import programs
from cablecal.sim.config import load_robot


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CABLECAL_JAX_CACHE", str(tmp_path))
    monkeypatch.setattr(programs, "_LOADED", {})  # as in a fresh process
    return tmp_path / "programs"


def _fun(tree, x):
    """A function of a custom pytree node (a robot) and an array, with a loop inside."""
    a = jnp.asarray(tree.anchors_m, x.dtype)
    return jax.lax.fori_loop(0, 3, lambda i, v: jnp.tanh(v @ a.T @ a), x).sum(axis=1), a.mean()


def test_stored_call_equals_jit_and_is_loaded_later(cache, monkeypatch, default_config):
    robot = load_robot(default_config)
    x = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    want = jax.jit(_fun)(robot, x)
    got = programs.stored_call("test/fun", _fun, robot, x)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-6)
    files = list(cache.glob("*.jaxexport"))
    assert len(files) == 1
    monkeypatch.setattr(programs, "_LOADED", {})  # a new process: loads, does not trace
    monkeypatch.setattr(programs, "_export", lambda *a: pytest.fail("traced again"))
    again = programs.stored_call("test/fun", _fun, robot, x)
    np.testing.assert_array_equal(np.asarray(again[0]), np.asarray(got[0]))


def test_bad_file_is_traced_again(cache, default_config):
    robot = load_robot(default_config)
    x = np.ones((4, 3), np.float32)
    programs.stored_call("test/fun", _fun, robot, x)
    (path,) = cache.glob("*.jaxexport")
    path.write_bytes(b"not a program")
    programs._LOADED.clear()
    got = programs.stored_call("test/fun", _fun, robot, x)
    np.testing.assert_allclose(np.asarray(got[0]), np.asarray(jax.jit(_fun)(robot, x)[0]))
    assert path.read_bytes() != b"not a program"


@pytest.mark.fast
def test_key_follows_name_shapes_and_values(default_config):
    robot = load_robot(default_config)
    x = np.ones((4, 3), np.float32)
    base = programs.program_key("a", (robot, x))
    assert base == programs.program_key("a", (robot, x.copy()))
    assert base != programs.program_key("b", (robot, x))
    assert base != programs.program_key("a", (robot, np.ones((5, 3), np.float32)))
    assert base != programs.program_key("a", (robot, np.ones((4, 3), np.float64)))
    moved = robot.replace(anchors_m=np.asarray(robot.anchors_m) + 1e-9)
    assert programs.value_digest(moved) != programs.value_digest(robot)
    assert programs.value_digest(robot) == programs.value_digest(load_robot(default_config))


@pytest.mark.fast
def test_off_with_the_cache(tmp_path, monkeypatch, default_config):
    monkeypatch.setenv("CABLECAL_JAX_CACHE", "0")
    monkeypatch.setattr(programs, "_export", lambda *a: pytest.fail("exported without a cache"))
    got = programs.stored_call("test/fun", _fun, load_robot(default_config), np.ones((2, 3)))
    assert np.asarray(got[0]).shape == (2,)
