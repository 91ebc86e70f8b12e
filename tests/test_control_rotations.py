"""Rotation helpers of lerobot_ccvla.control: conversions, SLERP, the tool-down action convention."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_ccvla.control import (
    Q_TOOL_DOWN,
    action_rotvec_to_quat,
    mat_from_quat,
    quat_conj,
    quat_error,
    quat_from_mat,
    quat_from_rotvec,
    quat_mul,
    quat_to_action_rotvec,
    rotvec_from_quat,
    slerp,
)
from lerobot_ccvla.schema import R_TOOL_DOWN

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = (
    st.tuples(finite, finite, finite, finite)
    .filter(lambda q: np.linalg.norm(q) > 0.1)
    .map(lambda q: np.asarray(q) / np.linalg.norm(q))
)
rotvecs = (
    st.tuples(*(st.floats(-3.0, 3.0, allow_nan=False),) * 3)
    .map(np.asarray)
    .filter(lambda r: np.linalg.norm(r) < math.pi - 1e-3)
)


def _rodrigues(r):
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * Kx @ Kx


def _same_rot(q1, q2, tol=1e-9):
    return abs(abs(float(np.dot(q1, q2))) - 1.0) < tol


@settings(max_examples=60, deadline=None)
@given(rotvecs)
def test_rotvec_roundtrip_and_matrix_agree_with_rodrigues(r):
    q = quat_from_rotvec(r)
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(rotvec_from_quat(q), r, atol=1e-9)
    np.testing.assert_allclose(rotvec_from_quat(-q), r, atol=1e-9)  # q and −q are the same rotation
    np.testing.assert_allclose(mat_from_quat(q), _rodrigues(r), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(quats, quats)
def test_product_matches_matrices_and_mat_roundtrip(a, b):
    np.testing.assert_allclose(mat_from_quat(quat_mul(a, b)), mat_from_quat(a) @ mat_from_quat(b), atol=1e-12)
    assert _same_rot(quat_from_mat(mat_from_quat(a)), a)
    assert _same_rot(quat_mul(a, quat_conj(a)), np.array([1.0, 0, 0, 0]))


def test_small_angles_are_exact():
    for th in (0.0, 1e-12, 1e-8, 1e-6, 1e-4):
        r = np.array([th, -2 * th, 0.5 * th])
        np.testing.assert_allclose(rotvec_from_quat(quat_from_rotvec(r)), r, rtol=1e-10, atol=1e-300)


def test_tool_down_convention():
    np.testing.assert_allclose(mat_from_quat(Q_TOOL_DOWN), R_TOOL_DOWN, atol=1e-15)
    np.testing.assert_allclose(mat_from_quat(action_rotvec_to_quat([0, 0, 0])), R_TOOL_DOWN, atol=1e-15)
    r = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(
        mat_from_quat(action_rotvec_to_quat(r)), _rodrigues(r) @ R_TOOL_DOWN, atol=1e-12
    )
    np.testing.assert_allclose(quat_to_action_rotvec(action_rotvec_to_quat(r)), r, atol=1e-12)
    # a 0.01 rad tilt does not wrap (absolute rotvecs do at tool-down)
    np.testing.assert_allclose(
        quat_to_action_rotvec(action_rotvec_to_quat([0.01, 0, 0])), [0.01, 0, 0], atol=1e-12
    )


@settings(max_examples=60, deadline=None)
@given(quats, rotvecs)
def test_quat_error_is_the_log_of_the_relative_rotation(q_ref, e):
    q = quat_mul(quat_from_rotvec(e), q_ref)
    np.testing.assert_allclose(quat_error(q, q_ref), e, atol=1e-9)
    np.testing.assert_allclose(quat_error(q_ref, q_ref), 0.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(quats, quats, st.floats(0.0, 1.0))
def test_slerp_properties(q0, q1, s):
    out = slerp(q0, q1, s)
    assert abs(np.linalg.norm(out) - 1) < 1e-12
    assert _same_rot(slerp(q0, q1, 0.0), q0)
    assert _same_rot(slerp(q0, q1, 1.0), q1)
    assert _same_rot(slerp(q0, -q1, s), out)  # q1 vs −q1: the same shortest path
    # on the geodesic: angle(q0, out) = s · angle(q0, q1) (constant rate) and the two parts add up
    total = np.linalg.norm(quat_error(q1, q0))
    a = np.linalg.norm(quat_error(out, q0))
    b = np.linalg.norm(quat_error(q1, out))
    assert abs(a - s * total) < 1e-8
    assert abs(a + b - total) < 1e-8


def test_slerp_constant_rate_and_axis():
    q0 = quat_from_rotvec([0.0, 0.0, 0.0])
    q1 = quat_from_rotvec([0.0, 0.0, 2.0])
    for s in np.linspace(0, 1, 11):
        np.testing.assert_allclose(quat_error(slerp(q0, q1, s), q0), [0, 0, 2.0 * s], atol=1e-12)
    # near-parallel inputs stay well conditioned
    q2 = quat_from_rotvec([1e-10, 0.0, 0.0])
    np.testing.assert_allclose(quat_error(slerp(q0, q2, 0.5), q0), [5e-11, 0, 0], rtol=1e-6, atol=1e-20)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="shape"):
        quat_from_rotvec([1.0, 2.0])
    with pytest.raises(ValueError, match="NaN"):
        quat_mul([np.nan, 0, 0, 0], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="zero norm"):
        slerp([0, 0, 0, 0], [1, 0, 0, 0], 0.5)
