"""Inverse kinematics against hand-computed values; the robot as a pytree."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cablecal.sim.robot import (
    command_lengths,
    forward_kinematics,
    ik,
    in_workspace,
    pulley_geometry,
)


def test_robot_is_a_pytree(robot):
    leaves = jax.tree_util.tree_leaves(robot)
    assert len(leaves) >= 9
    f = jax.jit(lambda r, t: ik(r, t))
    np.testing.assert_allclose(f(robot, jnp.zeros(3)), ik(robot, jnp.zeros(3)), rtol=1e-6)


@pytest.mark.fast
def test_ik_straight_hand_computed(robot):
    # attachment point (0, 0, 0.3); anchor (-4, -1.5, 3): d = sqrt(16 + 2.25 + 7.29)
    expected = math.sqrt(4.0**2 + 1.5**2 + 2.7**2)
    np.testing.assert_allclose(ik(robot, jnp.zeros(3), pulley=False), [expected] * 4, rtol=1e-6)
    t = jnp.array([1.0, 0.5, 0.7])
    p = np.array([1.0, 0.5, 1.0])
    hand = [np.linalg.norm(p - a) for a in np.asarray(robot.anchors_m)]
    np.testing.assert_allclose(ik(robot, t, pulley=False), hand, rtol=1e-6)


def test_pulley_geometry_hand_computed():
    r = 0.1
    # point straight below the pulley's far side: wrap half a turn, free span = drop
    length, exit_m = pulley_geometry(jnp.zeros(3), jnp.array([2 * r, 0.0, -3.0]), r)
    np.testing.assert_allclose(length, r * math.pi + 3.0, rtol=1e-5)
    np.testing.assert_allclose(exit_m, [2 * r, 0.0, 0.0], atol=1e-6)
    # point level with the pulley top, far out: wrap a quarter turn, free span horizontal
    length, exit_m = pulley_geometry(jnp.zeros(3), jnp.array([5.0, 0.0, r]), r)
    np.testing.assert_allclose(length, r * math.pi / 2 + 5.0 - r, rtol=1e-5)
    np.testing.assert_allclose(exit_m, [r, 0.0, r], atol=1e-6)


def test_pulley_zero_radius_is_straight(robot):
    t = jnp.array([[0.3, -0.2, 0.5], [3.0, 1.0, 1.1]])
    a = jnp.asarray(robot.anchors_m)
    straight = ik(robot, t, pulley=False)
    zero = jnp.linalg.norm(t[:, None, :] + jnp.asarray(robot.attach_offset_m) - a, axis=-1)
    np.testing.assert_allclose(straight, zero, rtol=1e-6)
    np.testing.assert_allclose(
        pulley_geometry(a, t[:, None, :] + jnp.asarray(robot.attach_offset_m), 0.0)[0],
        straight,
        rtol=1e-6,
    )


@pytest.mark.fast
def test_pulley_exit_point_consistent(robot):
    # the free span equals |p - exit| and the exit point lies on the pulley circle
    a = jnp.asarray(robot.anchors_m[0])
    p = jnp.array([1.0, 0.4, 1.3])
    r = 0.05
    length, exit_m = pulley_geometry(a, p, r)
    u = p - a
    e = jnp.array([u[0], u[1], 0.0]) / jnp.linalg.norm(u[:2])
    centre = a + r * e
    np.testing.assert_allclose(jnp.linalg.norm(exit_m - centre), r, rtol=1e-4)
    # cable leaves tangentially: (p - exit) is perpendicular to (exit - centre)
    np.testing.assert_allclose(jnp.dot(p - exit_m, exit_m - centre), 0.0, atol=1e-6)
    assert float(length) > float(jnp.linalg.norm(p - exit_m))


def test_ik_vectorised_shapes(robot):
    t = jnp.zeros((5, 7, 3))
    assert ik(robot, t).shape == (5, 7, 4)
    assert command_lengths(robot, t).shape == (5, 7, 4)


@settings(max_examples=25, deadline=None)
@given(st.floats(-3.5, 3.5), st.floats(-1.4, 1.4), st.floats(0.0, 1.2), st.booleans())
def test_ik_forward_round_trip(robot, x, y, z, pulley):
    t = jnp.array([x, y, z])
    back = forward_kinematics(robot, ik(robot, t, pulley=pulley), pulley=pulley)
    np.testing.assert_allclose(back, t, atol=2e-4)


def test_in_workspace(robot):
    pts = jnp.array([[0.0, 0.0, 0.5], [3.6, 0.0, 0.5], [0.0, 0.0, -0.01]])
    assert in_workspace(robot, pts).tolist() == [True, False, False]
    assert in_workspace(robot, pts, margin_m=0.2).tolist() == [True, True, True]
