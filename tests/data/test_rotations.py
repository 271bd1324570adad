import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from forecaster.data import rotations as rot

finite = st.floats(-3.0, 3.0, allow_nan=False, width=64)
expmaps = arrays(np.float64, (7, 3), elements=finite)


@settings(max_examples=60, deadline=None)
@given(expmaps)
def test_rotmat_is_orthonormal_with_det_one(r):
    m = rot.expmap_to_rotmat(r)
    assert np.allclose(m @ np.swapaxes(m, -1, -2), np.eye(3), atol=1e-6)
    assert np.allclose(np.linalg.det(m), 1.0, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(expmaps)
def test_expmap_rotmat_round_trip(r):
    m = rot.expmap_to_rotmat(r)
    back = rot.expmap_to_rotmat(rot.rotmat_to_expmap(m))
    assert np.allclose(back, m, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(expmaps)
def test_quaternion_round_trip(r):
    m = rot.expmap_to_rotmat(r)
    q = rot.rotmat_to_quat(m)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0)
    assert np.allclose(rot.quat_to_rotmat(q), m, atol=1e-6)  # Rodrigues uses float32 eps


def test_small_angles_keep_axis():
    r = np.array([[1e-3, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, np.pi - 1e-3]])
    assert np.allclose(rot.rotmat_to_expmap(rot.expmap_to_rotmat(r)), r, atol=1e-6)


def _axis(axis: int, angle: np.ndarray) -> np.ndarray:
    v = np.zeros(angle.shape + (3,))
    v[..., axis] = angle
    return rot.expmap_to_rotmat(v)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, (5, 3), elements=st.floats(-1.5, 1.5, allow_nan=False, width=64)))
def test_euler_inverts_the_benchmark_convention(e):
    # Martinez's rotmat2euler inverts R = Rx(-e1) @ Ry(-e2) @ Rz(-e3).
    m = _axis(0, -e[:, 0]) @ _axis(1, -e[:, 1]) @ _axis(2, -e[:, 2])
    assert np.allclose(rot.rotmat_to_euler(m), e, atol=1e-6)


def test_gimbal_lock_branch():
    m = rot.expmap_to_rotmat(np.array([0.0, np.pi / 2, 0.0]))
    m[0, 2] = np.sign(m[0, 2])  # exactly +-1, as in the reference code's branch
    e = rot.rotmat_to_euler(m)
    assert np.isfinite(e).all() and e[2] == 0.0


@settings(max_examples=30, deadline=None)
@given(expmaps)
def test_torch_matches_numpy(r):
    ours = rot.expmap_to_rotmat_torch(torch.from_numpy(r)).numpy()
    assert np.allclose(ours, rot.expmap_to_rotmat(r), atol=1e-10)
