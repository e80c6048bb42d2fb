"""Protocols: which (scene, target, start) triples avdb and eat give, on hand-made scene facts and
on the real AVD metadata (the EAT list of 1500 episodes)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mapping.datasets import default_avd_root
from common.errors import DataError
from pipelines.evaluation.protocols import (
    ProtocolConfig,
    ProtocolEpisode,
    SceneInfo,
    _difficulty,
    eat_target_name,
    protocol_episodes,
    read_eat_list,
    sample_episodes,
    scene_info_from_scene,
)

AVD = default_avd_root()
needs_avd = pytest.mark.skipif(not (AVD / "Home_005_2" / "annotations.json").is_file(), reason="real AVD metadata not found")


def _info(initial: dict | None = None, scene: str = "synth_x") -> SceneInfo:
    images = tuple(f"im{i:02d}.jpg" for i in range(20))
    return SceneInfo(
        bundle_dir="/b", scene=scene, difficulty="easy", scene_dir=Path("/nowhere") / scene, image_names=images,
        instances=("coca_cola_glass_bottle", "hunts_sauce", "softsoap_white"),
        images_showing={"coca_cola_glass_bottle": frozenset(images[:15]), "hunts_sauce": frozenset(images[:2])},
        instance_ids={"coca_cola_glass_bottle": 5, "hunts_sauce": 12, "softsoap_white": 24},
        initial_positions=initial,
    )


def test_avdb_uses_initial_positions_where_the_scene_has_them():
    info = _info({"coca_cola_glass_bottle": ("im03.jpg", "im01.jpg"), "hunts_sauce": ("im05.jpg", "not_a_pose.jpg")})
    eps = protocol_episodes("avdb", info)
    assert eps == [
        ProtocolEpisode("synth_x", "coca_cola_glass_bottle", "im01.jpg"),
        ProtocolEpisode("synth_x", "coca_cola_glass_bottle", "im03.jpg"),
        ProtocolEpisode("synth_x", "hunts_sauce", "im05.jpg"),
    ]


def test_avdb_without_initial_positions_samples_starts_that_do_not_see_the_target():
    cfg = ProtocolConfig(starts_per_target=4)
    eps = protocol_episodes("avdb", _info(), cfg, seed=0)
    by_target: dict[str, list[str]] = {}
    for e in eps:
        by_target.setdefault(e.target, []).append(e.start_image)
    assert sorted(by_target) == ["coca_cola_glass_bottle", "hunts_sauce", "softsoap_white"]  # every instance in turn
    assert len(by_target["coca_cola_glass_bottle"]) == 4
    assert not set(by_target["coca_cola_glass_bottle"]) & set(_info().images_showing["coca_cola_glass_bottle"])
    assert protocol_episodes("avdb", _info(), cfg, seed=0) == eps
    assert protocol_episodes("avdb", _info(), cfg, seed=1) != eps
    few = protocol_episodes("avdb", _info(), ProtocolConfig(starts_per_target=50))
    assert sum(e.target == "coca_cola_glass_bottle" for e in few) == 5  # only 5 images do not show it


def test_eat_on_a_scene_outside_the_list_takes_its_targets_and_groups():
    info = _info({"coca_cola_glass_bottle": ("im16.jpg",), "softsoap_white": ("im02.jpg",)})
    eps = protocol_episodes("eat", info)
    assert eps == [ProtocolEpisode("synth_x", "coca_cola_glass_bottle", "im16.jpg")]  # hunts, softsoap: not EAT targets
    assert eat_target_name("softsoap_white", info.instance_ids) == "softsoap"
    assert eat_target_name("coca_cola_glass_bottle", info.instance_ids) == "coca_cola_glass_bottle"


def test_sample_episodes_keeps_at_most_n_per_scene_in_list_order():
    eps = [ProtocolEpisode(s, "t", f"{i:03d}") for s in ("a", "b") for i in range(30)] + [ProtocolEpisode("c", "t", "x")]
    sub = sample_episodes(eps, 7, seed=2)
    assert [sum(e.scene == s for e in sub) for s in "abc"] == [7, 7, 1]
    assert sub == sorted(sub) and set(sub) <= set(eps)
    assert sample_episodes(eps, 7, seed=2) == sub and sample_episodes(eps, 7, seed=3) != sub
    assert sample_episodes(eps, None, 0) == eps
    with pytest.raises(DataError):
        sample_episodes(eps, -1, 0)


def test_difficulty_from_the_paper_or_the_synthetic_preset(tmp_path):
    assert _difficulty("Home_003_2", tmp_path) == "hard"
    assert _difficulty("Home_099_1", tmp_path) == "unknown"
    (tmp_path / "ground_truth").mkdir()
    (tmp_path / "ground_truth" / "scene.json").write_text(json.dumps({"preset": "medium"}))
    assert _difficulty("Home_003_2", tmp_path) == "medium"


def test_bad_protocol_is_a_data_error():
    with pytest.raises(DataError, match="protocol"):
        protocol_episodes("habitat", _info())


@pytest.mark.real_avd
@needs_avd
def test_eat_on_the_real_scenes_is_the_listed_1500_episodes():
    rows = read_eat_list(AVD)
    assert len(rows) == 1500
    total = 0
    for scene, diff in (("Home_005_2", "easy"), ("Home_001_2", "medium"), ("Home_003_2", "hard")):
        info = scene_info_from_scene("/b/" + scene, AVD / scene)
        assert info.difficulty == diff and info.initial_positions is None
        eps = protocol_episodes("eat", info)
        assert len(eps) == 500
        assert {(e.target, e.start_image) for e in eps} == {(t, s) for sc, t, s in rows if sc == scene}
        assert len({e.target for e in eps}) == 5
        total += len(eps)
    assert total == 1500


@pytest.mark.real_avd
@needs_avd
def test_avdb_on_a_real_scene_samples_every_annotated_instance():
    info = scene_info_from_scene("/b", AVD / "Home_005_2")
    eps = protocol_episodes("avdb", info, ProtocolConfig(starts_per_target=3))
    assert {e.target for e in eps} == set(info.instances) and len(info.instances) > 5
    assert len(eps) == 3 * len(info.instances)
    assert all(e.start_image not in info.images_showing[e.target] for e in eps)
