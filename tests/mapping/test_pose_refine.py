"""Pose refinement (`mapping.pose_refine`) on the session's tiny synthetic scene: a known injected
COLMAP-like error is removed, exact poses stay exact, the same inputs give the same bytes; the
pieces (rigid fit, pose graph from poses) against closed-form answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapping.avd import load_scene
from mapping.build_config import RefineConfig
from common.errors import ConfigError
from mapping.pose_refine import graph_with_poses, refine_poses, rigid_fit, scene_with_poses
from mapping.synthetic.pose_noise import perturb_poses
from mapping.synthetic.sensors import PoseNoiseModel

#: Per-position errors only (the part refinement corrects), larger than the kinect model's.
POSITION_NOISE = PoseNoiseModel(
    image_rotation_std_rad=0.0, image_translation_std_m=0.0, position_translation_std_m=0.03,
    position_height_std_m=0.005, position_yaw_std_rad=math.radians(1.0), scale_error_std=0.01,
)


@pytest.fixture(scope="module")
def exact(tiny_scene):
    scene = load_scene(tiny_scene)
    return scene, np.stack([im.T_world_cam for im in scene.images])


@pytest.fixture(scope="module")
def noisy(exact):
    scene, T = exact
    P = perturb_poses(T, scene.pose_graph().position_id, np.random.default_rng(1), POSITION_NOISE).poses
    return scene_with_poses(scene, P), P


@pytest.fixture(scope="module")
def refined(noisy):
    scene, _ = noisy
    return refine_poses(scene, scene.pose_graph(), RefineConfig())


def _yaw_error_deg(T: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    a, b = np.arctan2(T[:, 1, 2], T[:, 0, 2]), np.arctan2(T_true[:, 1, 2], T_true[:, 0, 2])
    return np.degrees(np.abs(np.angle(np.exp(1j * (a - b)))))


def test_refinement_removes_an_injected_position_error(exact, noisy, refined) -> None:
    _, T = exact
    _, P = noisy
    before = np.linalg.norm(P[:, :3, 3] - T[:, :3, 3], axis=1)
    after = np.linalg.norm(refined.T_world_cam[:, :3, 3] - T[:, :3, 3], axis=1)
    assert refined.applied and refined.info["positions_refined"] == refined.info["fragments"] > 10
    assert np.median(before) > 0.02
    # The gauge is the noisy centres' best rigid fit, so what is left is the registration's error
    # plus the mean of the injected offsets: millimetres, not centimetres.
    assert np.median(after) < 0.25 * np.median(before) and np.median(after) < 0.008
    assert after.max() < 0.5 * before.max()
    assert np.median(_yaw_error_deg(refined.T_world_cam, T)) < 0.5 * np.median(_yaw_error_deg(P, T))
    assert refined.info["correction_median_m"] == pytest.approx(float(np.median(np.linalg.norm(refined.T_world_cam[:, :3, 3] - P[:, :3, 3], axis=1))), abs=1e-5)


def test_views_of_a_position_share_one_rigid_correction(noisy, refined) -> None:
    scene, P = noisy
    pid = scene.pose_graph().position_id
    for p in np.unique(pid)[:4]:
        C = refined.correction[p]
        assert np.allclose(C[:3, :3] @ C[:3, :3].T, np.eye(3), atol=1e-9)
        for i in np.flatnonzero(pid == p):
            assert np.allclose(refined.T_world_cam[i], C @ P[i], atol=1e-9)


def test_same_inputs_same_bytes(noisy, refined) -> None:
    scene, _ = noisy
    again = refine_poses(scene, scene.pose_graph(), RefineConfig())
    assert again.T_world_cam.tobytes() == refined.T_world_cam.tobytes()
    assert again.info == refined.info


def test_exact_poses_are_kept(exact) -> None:
    scene, T = exact
    r = refine_poses(scene, scene.pose_graph(), RefineConfig())
    assert not r.applied and r.info["correction_median_m"] < RefineConfig().min_median_correction_m
    assert np.array_equal(r.T_world_cam, T) and np.array_equal(r.correction, np.repeat(np.eye(4)[None], len(r.correction), axis=0))


def test_rigid_fit_recovers_a_known_transform() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(-3, 3, (50, 3))
    R = Rotation.from_euler("zyx", [0.3, -0.05, 0.02]).as_matrix()
    b = a @ R.T + [0.4, -1.0, 0.02]
    T = rigid_fit(a, b)
    assert np.allclose(T[:3, :3], R, atol=1e-12) and np.allclose(T[:3, 3], [0.4, -1.0, 0.02], atol=1e-12)


def test_graph_with_poses_derives_what_the_reader_derives(exact, noisy) -> None:
    scene, _ = exact
    noisy_scene, P = noisy
    g = graph_with_poses(scene.pose_graph(), P)
    h = noisy_scene.pose_graph()
    assert np.array_equal(g.position_xy_m, h.position_xy_m) and np.array_equal(g.camera_z_m, h.camera_z_m)
    assert np.allclose(g.heading_rad, h.heading_rad, atol=1e-12) and np.array_equal(g.next_pose, h.next_pose)
    with pytest.raises(ValueError, match="must be"):
        graph_with_poses(scene.pose_graph(), P[:-1])


@pytest.mark.parametrize("override", ["voxel_size_m=0", "max_correspondence_m=[0.1]", "depth_min_m=5.0", "min_fitness=2"])
def test_bad_refine_settings_are_one_line_errors(override: str) -> None:
    from mapping.build_config import load_build_config

    with pytest.raises(ConfigError, match=r"refine\.") as exc:
        load_build_config(overrides=[f"refine.{override}"])
    assert "\n" not in str(exc.value)


def test_planar_part_keeps_yaw_and_the_centres_motion() -> None:
    from mapping.pose_refine import planar_fit, planar_part, yaw_of

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", [0.2, 0.01, -0.02]).as_matrix()
    T[:3, 3] = [0.03, -0.02, 0.004]
    c = np.array([2.0, 1.0, 1.0])
    P = planar_part(T, c)
    assert yaw_of(P[:3, :3]) == pytest.approx(yaw_of(T[:3, :3])) and np.allclose(P[2], [0, 0, 1, 0])
    assert np.allclose((P[:3, :3] @ c + P[:3, 3])[:2], (T[:3, :3] @ c + T[:3, 3])[:2])
    a = np.random.default_rng(0).uniform(-3, 3, (30, 3))
    Q = planar_part(T, np.zeros(3))
    F = planar_fit(a, a @ Q[:3, :3].T + Q[:3, 3] + [0, 0, 0.3])  # a height offset is not fitted
    assert np.allclose(F, Q, atol=1e-12)


def test_planar_refinement_adds_no_tilt(exact, noisy, refined) -> None:
    _, T = exact
    _, P = noisy
    down = np.degrees(np.arccos(np.clip(np.einsum("ni,ni->n", refined.T_world_cam[:, :3, 1], T[:, :3, 1]), -1, 1)))
    assert np.all(np.abs(refined.correction[:, 2] - [0, 0, 1, 0]) < 1e-12)  # no tilt, no height change
    assert np.median(down) < 0.1 and np.allclose(refined.T_world_cam[:, 2, 3], P[:, 2, 3], atol=1e-11)


def test_the_screening_pass_skips_the_full_one_only_where_poses_agree(exact, noisy, refined) -> None:
    """Exact poses: the screening pass (a few views per position) finds them consistent and the
    full registration is skipped. Perturbed poses: it finds the error, and the full pass gives what
    it gives without screening (the screen decides, it never changes the result)."""
    scene, _ = exact
    r = refine_poses(scene, scene.pose_graph(), RefineConfig())
    assert r.info["screened"] and r.info["screen_correction_median_m"] < RefineConfig().min_median_correction_m
    noisy_scene, _ = noisy
    assert refined.applied and refined.info["screened"] is False
    assert refined.info["screen_correction_median_m"] >= RefineConfig().min_median_correction_m
    unscreened = refine_poses(noisy_scene, noisy_scene.pose_graph(), RefineConfig(screen_views_per_position=0))
    assert unscreened.T_world_cam.tobytes() == refined.T_world_cam.tobytes() and "screened" not in unscreened.info


def test_the_screen_judges_only_by_the_positions_it_registered(monkeypatch) -> None:
    """A screen that registers a minority of the positions is inconclusive (the full pass runs);
    one that registers the majority judges by their views alone, not by the identity the others keep."""
    from types import SimpleNamespace

    from mapping import pose_refine as P
    from mapping.build_config import RefineConfig

    n_pos, views = 4, 3
    T_in = np.repeat(np.eye(4)[None], n_pos * views, axis=0)
    scene = SimpleNamespace(images=[SimpleNamespace(T_world_cam=T) for T in T_in])
    graph = SimpleNamespace(position_id=np.repeat(np.arange(n_pos), views))
    shifted = np.eye(4)
    shifted[0, 3] = 0.05  # 5 cm: a correction the full pass must apply
    calls = []

    def fake_multiway(frags, T, pid, n, cfg, distances_m=None):
        registered = np.array(screen_registers)
        correction = np.repeat(np.eye(4)[None], n, axis=0)
        correction[registered] = shifted
        calls.append("screen" if distances_m is not None else "full")
        return correction, {"fragments": n, "edges": 0, "pairs_dropped": 0, "positions_refined": int(registered.sum())}, registered

    monkeypatch.setattr(P, "position_fragments", lambda *a, **k: {})
    monkeypatch.setattr(P, "_multiway", fake_multiway)
    cfg = RefineConfig()
    for screen_registers, want in (([True, False, False, False], ["screen", "full"]),  # a minority: inconclusive
                                   ([True, True, True, False], ["screen", "full"]),  # the majority, 5 cm off: refine
                                   ):  # fmt: skip
        calls.clear()
        P.refine_poses(scene, graph, cfg)
        assert calls == want, screen_registers
    shifted[0, 3] = 0.001  # the registered majority agrees to a millimetre: the full pass is skipped
    calls.clear()
    screen_registers = [True, True, True, False]
    ref = P.refine_poses(scene, graph, cfg)
    assert calls == ["screen"] and not ref.applied and ref.info["screened"]
