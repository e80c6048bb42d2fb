"""Property-based: whatever is wrong with annotations.json or image_structs.mat, the reader either
reads the scene or raises one `DataError` line naming the file, never another exception."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapping.avd import load_scene
from common.errors import DataError
from tests.avd_fixtures import write_minimal_scene

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 5000) | st.floats(allow_nan=True) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=7) | st.dictionaries(st.text(max_size=12), children, max_size=5),
    max_leaves=12,
)
FIELDS = ["bounding_boxes", "forward", "backward", "left", "right", "rotate_cw", "rotate_ccw"]
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    root = tmp_path_factory.mktemp("tmpl") / "S"
    write_minimal_scene(root, n_positions=2)
    return root


def _copy(template, tmp_path_factory):
    dst = tmp_path_factory.mktemp("case") / "S"
    shutil.copytree(template, dst)
    return dst


def _check(root, bad_file):
    try:
        load_scene(root)
    except DataError as exc:
        text = str(exc)
        assert "\n" not in text
        assert bad_file in text or "instance_id_map" in text, text


@SETTINGS
@given(data=st.data())
def test_mistyped_annotation_fields(template, tmp_path_factory, data):
    root = _copy(template, tmp_path_factory)
    ann = json.loads((root / "annotations.json").read_text())
    names = sorted(ann)
    for _ in range(data.draw(st.integers(1, 4))):
        name = data.draw(st.sampled_from(names))
        field = data.draw(st.sampled_from(FIELDS))
        ann[name][field] = data.draw(json_values)
    (root / "annotations.json").write_text(json.dumps(ann))
    _check(root, "annotations.json")


@SETTINGS
@given(data=st.data())
def test_mistyped_boxes(template, tmp_path_factory, data):
    root = _copy(template, tmp_path_factory)
    ann = json.loads((root / "annotations.json").read_text())
    name = data.draw(st.sampled_from(sorted(ann)))
    box = data.draw(st.lists(st.integers(-10, 3000) | st.floats(allow_nan=True) | st.text(max_size=3), min_size=0, max_size=8))
    ann[name]["bounding_boxes"] = [box]
    (root / "annotations.json").write_text(json.dumps(ann))
    _check(root, "annotations.json")


@pytest.mark.parametrize("name", ["annotations.json", "image_structs.mat"])
@SETTINGS
@given(cut=st.floats(0.0, 0.999))
def test_truncated_files(template, tmp_path_factory, name, cut):
    root = _copy(template, tmp_path_factory)
    raw = (root / name).read_bytes()
    (root / name).write_bytes(raw[: int(len(raw) * cut)])
    _check(root, name)


@SETTINGS
@given(data=st.data())
def test_inconsistent_mat_fields(template, tmp_path_factory, data):
    """Wrong shapes, types, missing images, a bad scale: DataError naming the file, or a valid read."""
    root = _copy(template, tmp_path_factory)
    mat = scipy.io.loadmat(str(root / "image_structs.mat"))
    structs = mat["image_structs"]
    k = data.draw(st.integers(0, structs.shape[1] - 1))
    field = data.draw(st.sampled_from(["R", "t", "world_pos", "direction", "image_name"]))
    value = data.draw(
        st.sampled_from(
            [np.zeros((0, 0)), np.zeros((2, 2)), np.array([["x"]]), np.full((3, 1), np.nan), np.zeros((3, 1)), np.eye(3) * 2, np.array(["other.jpg"])]
        )
    )
    structs[0, k][field] = value
    scale = data.draw(st.sampled_from([mat["scale"], np.array([[0.0]]), np.array([["s"]]), np.array([[-3.0]])]))
    scipy.io.savemat(str(root / "image_structs.mat"), {"image_structs": structs, "scale": scale})
    _check(root, "image_structs.mat")
