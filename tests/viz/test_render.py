import cv2
import numpy as np
import pytest

from forecaster.data import skeleton
from forecaster.errors import ForecasterError
from forecaster.viz import render


def poses(layout: str, frames: int = 6, seed: int = 0) -> np.ndarray:
    """(frames, J, 3) mm: forward kinematics of random joint rotations, limbs spread out."""
    expmap = np.random.RandomState(seed).uniform(-0.6, 0.6, size=(frames, 99))
    xyz = skeleton.forward_kinematics(expmap)
    return xyz[:, list(skeleton.layout_joints(layout))]


def distance_to_segments(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 2) points, (E, 2) segment ends -> (N,) distance to the nearest segment."""
    ab = b - a  # (E, 2)
    t = np.einsum("nek,ek->ne", points[:, None] - a, ab) / np.maximum((ab**2).sum(-1), 1e-9)
    nearest = a + np.clip(t, 0, 1)[..., None] * ab  # (N, E, 2)
    return np.linalg.norm(points[:, None] - nearest, axis=-1).min(1)


@pytest.mark.parametrize("layout", skeleton.LAYOUTS)
def test_edges_of_every_layout_form_a_tree(layout):
    edges = skeleton.layout_edges(layout)
    size = skeleton.layout_size(layout)
    assert len(edges) == size - 1
    children = [child for _, child in edges]
    assert len(set(children)) == len(children)  # one parent each
    reached, frontier = set(), [next(p for p in range(size) if p not in children)]
    while frontier:
        node = frontier.pop()
        reached.add(node)
        frontier += [child for parent, child in edges if parent == node]
    assert reached == set(range(size))


def test_h36m17_edges_are_the_usual_bones():
    names = skeleton.layout_joint_names("h36m17")
    bones = {(names[p], names[c]) for p, c in skeleton.layout_edges("h36m17")}
    expected = {("hip", "r_hip"), ("r_knee", "r_ankle"), ("hip", "spine"), ("spine", "thorax")}
    expected |= {("thorax", "l_shoulder"), ("l_elbow", "l_wrist"), ("neck_nose", "head")}
    assert expected <= bones


def test_full_layout_edges_are_the_skeleton_tree():
    parents = skeleton.load_skeleton().parents
    assert skeleton.layout_edges("h36m32") == tuple((p, c) for c, p in enumerate(parents) if p >= 0)


def test_drawing_marks_every_projected_joint():
    pose = poses("h36m17", 1)[0]
    camera = render.Camera(320, 240).fit(pose)
    image = np.zeros((240, 320, 3), np.uint8)
    render.draw_pose(image, pose, "h36m17", camera, (255, 255, 255), thickness=2)
    pixels = np.round(camera.project(pose)).astype(int)
    assert np.all((pixels >= 0) & (pixels < [320, 240]))
    assert np.all(image[pixels[:, 1], pixels[:, 0]].max(-1) > 0)
    assert 0.005 < (image.max(-1) > 0).mean() < 0.3  # bones drawn, not a filled frame


def test_highlighting_a_chain_changes_only_pixels_near_its_bones():
    pose = poses("h36m17", 1, seed=3)[0]
    camera = render.Camera(320, 240).fit(pose)
    plain = render.draw_pose(np.zeros((240, 320, 3), np.uint8), pose, "h36m17", camera)
    lit = render.draw_pose(
        np.zeros((240, 320, 3), np.uint8),
        pose,
        "h36m17",
        camera,
        highlight={"left_arm": (0, 255, 0)},
    )
    changed = np.argwhere(np.any(plain != lit, -1))[:, ::-1].astype(float)  # (N, 2) x, y
    assert len(changed) > 20
    arm = set(skeleton.chains("h36m17")["left_arm"])
    ends = camera.project(pose)
    bones = [(p, c) for p, c in skeleton.layout_edges("h36m17") if c in arm]
    a, b = ends[[p for p, _ in bones]], ends[[c for _, c in bones]]
    assert distance_to_segments(changed, a, b).max() <= 5  # joint dots, antialiasing


def test_unknown_chain_and_bad_shapes_are_rejected():
    pose = poses("h36m17", 1)[0]
    image = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(ForecasterError, match="unknown chain"):
        render.draw_pose(
            image, pose, "h36m17", render.Camera(64, 48), highlight={"tail": (0, 0, 0)}
        )
    with pytest.raises(ForecasterError, match="must be"):
        render.draw_pose(image, pose[:5], "h36m17", render.Camera(64, 48))


def test_video_reopens_with_every_frame(tmp_path):
    frames = poses("h36m22", 9)
    predictions = np.repeat(frames[:, None], 5, axis=1)  # (T, H, J, 3)
    overlay = render.Overlay(stream_id="cam0", controls={"action": "walking"}, latency_ms=2.5)
    path = render.render_sequence(
        frames, "h36m22", tmp_path / "clip.mp4", predictions=predictions, overlay=overlay
    )
    capture = cv2.VideoCapture(str(path))
    count = 0
    while True:
        ok, image = capture.read()
        if not ok:
            break
        assert image.shape == (480, 640, 3)
        count += 1
    capture.release()
    assert count == len(frames)


def test_video_writer_rejects_a_frame_of_another_size(tmp_path):
    with render.VideoWriter(tmp_path / "v.mp4") as video:
        video.write(np.zeros((48, 64, 3), np.uint8))
        with pytest.raises(ForecasterError, match="differs"):
            video.write(np.zeros((40, 64, 3), np.uint8))
    assert video.frames_written == 1


def test_ghosts_fade_towards_the_last_predicted_frame():
    assert render.ghost_indices(25, "fade", 4) == [24, 18, 12, 6]
    assert render.ghost_indices(25, "last", 4) == [24]
    assert render.ghost_indices(2, "fade", 4) == [1, 0]
    assert render.ghost_indices(25, "none", 4) == []


def test_frame_shows_overlay_text_and_ghosts():
    frames = poses("h36m17", 2)
    camera = render.Camera().fit(frames)
    bare = render.compose_frame(camera, "h36m17", frames[0])
    full = render.compose_frame(
        camera, "h36m17", frames[0], frames[1:], render.Overlay("s1", {"k": 1}, 3.0, 7)
    )
    assert bare.shape == full.shape == (480, 640, 3)
    assert np.any(full[:100, :150] != bare[:100, :150])  # the text block
    assert np.any(full[:, 150:] != bare[:, 150:])  # the ghost


def test_strip_png_has_one_cell_per_shown_frame(tmp_path):
    observed, predicted = poses("h36m17", 10), poses("h36m17", 5, seed=1)
    out = tmp_path / "figs" / "strip.png"
    options = dict(n_transition=2, highlight="right_leg", step=2, height=150, cell_width=50)
    image = render.strip(observed, predicted, "h36m17", out, title="test", **options)
    shown = 5 + 2  # frames 1, 3, ..., 9 observed, then predicted 1 and 3
    read = cv2.imread(str(out))
    assert read is not None and read.shape == image.shape == (26 + 150 + 30, 50 * shown, 3)


def test_contact_sheet_grid_size():
    images = [np.zeros((30, 40, 3), np.uint8), np.zeros((20, 50, 3), np.uint8)] * 3
    sheet = render.contact_sheet(images, columns=4, pad=2)
    assert sheet.shape == (2 * 32 + 2, 4 * 52 + 2, 3)


def test_real_walking_is_upright_and_framed(data_dir):
    from forecaster.data.features import to_features
    from forecaster.data.h36m import read_sequence

    seq = read_sequence(data_dir / "S1" / "walking_1.txt.gz")[::2][:50]
    frames = to_features(seq, "xyz", "h36m17").reshape(len(seq), 17, 3)
    camera = render.Camera().fit(frames)
    pixels = camera.project(frames)  # (T, 17, 2)
    names = skeleton.layout_joint_names("h36m17")
    head, ankle = pixels[:, names.index("head")], pixels[:, names.index("r_ankle")]
    assert np.all(head[:, 1] < ankle[:, 1] - 200)  # head well above the feet in the image
    assert pixels[..., 1].min() >= 0.07 * 480 and pixels[..., 1].max() <= 0.93 * 480
    assert np.ptp(pixels[..., 1]) > 0.8 * 480  # fills the frame's height


def test_ghost_colours_run_from_near_to_far_and_differ():
    colours = [render.ghost_color(rank, 4) for rank in range(4)]  # farthest first
    assert colours[0] == render.PREDICTED and colours[-1] == render.NEAR_GHOST
    assert len(set(colours)) == 4
    assert render.ghost_color(0, 1) == render.PREDICTED


def test_overlay_speaks_in_seconds():
    assert render.Overlay("s1", time_s=6.04).lines() == ["stream s1", "t = 6.0 s"]
