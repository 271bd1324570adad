import numpy as np
import pytest
import torch

from forecaster.data import skeleton
from forecaster.data.features import feature_chains, feature_size
from forecaster.errors import ForecasterError


@pytest.mark.parametrize("layout", skeleton.LAYOUTS)
def test_chains_partition_the_joints(layout):
    parts = skeleton.chains(layout)
    assert tuple(parts) == skeleton.CHAIN_NAMES
    flat = sorted(j for joints in parts.values() for j in joints)
    assert flat == list(range(skeleton.layout_size(layout)))
    assert all(parts[name] for name in skeleton.CHAIN_NAMES)


def test_chains_follow_joint_names():
    names = skeleton.layout_joint_names("h36m17")
    parts = skeleton.chains("h36m17")
    assert {names[i] for i in parts["right_arm"]} == {"r_shoulder", "r_elbow", "r_wrist"}
    assert {names[i] for i in parts["left_leg"]} == {"l_hip", "l_knee", "l_ankle"}
    assert "head" in {names[i] for i in parts["torso"]}
    names32 = skeleton.layout_joint_names("h36m32")
    assert {names32[i] for i in skeleton.chains("h36m32")["left_arm"]} >= {"LeftHand", "LeftArm"}


@pytest.mark.parametrize(("rep", "layout"), [("expmap", "h36m32"), ("xyz", "h36m17"),
                                             ("xyz", "h36m22"), ("xyz", "h36m32")])  # fmt: skip
def test_feature_chains_split_and_reassemble_exactly(rep, layout):
    dims = feature_chains(rep, layout)
    size = feature_size(rep, layout)
    flat = sorted(i for v in dims.values() for i in v)
    assert flat == list(range(size))
    pose = np.random.RandomState(0).randn(4, size)
    rebuilt = np.empty_like(pose)
    for idx in dims.values():
        rebuilt[:, idx] = pose[:, idx]
    assert np.array_equal(rebuilt, pose)


def test_fk_preserves_bone_lengths():
    rng = np.random.RandomState(1)
    frames = rng.uniform(-1, 1, size=(6, 99))
    frames[:, :3] = rng.uniform(-1000, 1000, size=(6, 3))
    xyz = skeleton.forward_kinematics(frames, remove_global=False)
    expected = np.linalg.norm(skeleton.load_skeleton().offsets, axis=1)
    expected[0] = 0.0
    assert np.allclose(skeleton.bone_lengths(xyz), expected, atol=1e-3)
    # on the full tree a layout's bones are the skeleton's, root left out
    assert np.allclose(skeleton.layout_bone_lengths(xyz, "h36m32"), expected[1:], atol=1e-3)
    reduced = xyz[:, list(skeleton.layout_joints("h36m17"))]
    lengths = skeleton.layout_bone_lengths(reduced, "h36m17")
    assert lengths.shape == (6, 16) and np.ptp(lengths, axis=0).max() < 0.1  # mm, rigid


def test_fk_removes_global_motion():
    rng = np.random.RandomState(2)
    frames = rng.uniform(-1, 1, size=(3, 99))
    moved = frames.copy()
    moved[:, :6] = rng.uniform(-2, 2, size=(3, 6))
    a = skeleton.forward_kinematics(frames)
    b = skeleton.forward_kinematics(moved)
    assert np.allclose(a, b) and np.allclose(a[:, 0], 0.0)


def test_fk_torch_matches_numpy():
    frames = np.random.RandomState(3).uniform(-1, 1, size=(2, 5, 99))
    ours = skeleton.forward_kinematics_torch(torch.from_numpy(frames)).numpy()
    assert np.allclose(ours, skeleton.forward_kinematics(frames), atol=1e-6)


def test_unknown_names_list_valid_choices():
    with pytest.raises(ForecasterError, match="h36m17"):
        skeleton.check_layout("coco")
    with pytest.raises(ForecasterError, match="right_arm"):
        skeleton.check_chain("tail")
    with pytest.raises(ForecasterError, match="99 values"):
        skeleton.forward_kinematics(np.zeros((2, 98)))


def test_chain_index_names_each_joints_chain_and_is_read_only():
    from forecaster.data.skeleton import CHAIN_NAMES, chain_index, chains

    for layout in ("h36m17", "h36m22", "h36m32"):
        index = chain_index(layout)
        for position, joints in enumerate(chains(layout).values()):
            assert (index[list(joints)] == position).all()
        assert sorted(set(index.tolist())) == list(range(len(CHAIN_NAMES)))
        with pytest.raises(ValueError):
            index[0] = 1
