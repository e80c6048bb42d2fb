from __future__ import annotations

import json

import numpy as np
import pytest

from mapping.avd import load_scene
from common.errors import ConfigError, DataError, PompError
from pipelines.episode.detectors import (
    FileDetector,
    GroundTruthDetector,
    NoisyDetector,
    PerBoxNoisyDetector,
    TorchScriptDetector,
    parse_detector,
)
from pipelines.episode.detectors.parse import parse_detector_spec
from pipelines.episode.targets import TargetError, resolve_target
from tests.pipelines.scenes import COKE, SOFTSOAP, TAPATIO, write_box_scene

# torch 2.13 deprecates torch.jit; the detector still takes TorchScript files (issue 5).
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.*deprecated:DeprecationWarning")


def _many_boxes(i, name):
    # 4 coke boxes, 4 softsoap boxes, 2 background boxes per image
    return [[10 * k, 10, 10 * k + 8 + i % 3, 30, COKE, 1] for k in range(4)] + [
        [50 + 10 * k, 40, 58 + 10 * k, 60, SOFTSOAP[k % 3], 2] for k in range(4)
    ] + [[0, 0, 5, 5, 0, 1], [1, 1, 6, 6, 0, 1]]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return load_scene(write_box_scene(tmp_path_factory.mktemp("det") / "Home_900_1", n_positions=12, boxes_per_image=_many_boxes))


@pytest.fixture(scope="module")
def rgb_scene(tmp_path_factory):
    def boxes(i, name):
        return [[2, 2, 10, 10, COKE, 1]]

    return load_scene(write_box_scene(tmp_path_factory.mktemp("rgb") / "Home_901_1", n_positions=2, boxes_per_image=boxes, rgb_size=(32, 24)))


def _one_line(exc: BaseException) -> bool:
    return "\n" not in str(exc) and str(exc) != ""


# ---------------------------------------------------------------------------------- targets


def test_resolve_instance_and_group(scene):
    assert resolve_target("coca_cola_glass_bottle", scene) == frozenset({COKE})
    assert resolve_target("softsoap", scene) == frozenset(SOFTSOAP)


@pytest.mark.parametrize("name, what", [("coca_cola_glass_bottel", "did you mean 'coca_cola_glass_bottle'"), ("tapatio_hot_sauce", "does not appear"), ("honey_bunches", "does not appear")])
def test_unknown_or_absent_target_is_a_one_line_error(scene, name, what):
    with pytest.raises(TargetError) as e:
        resolve_target(name, scene)
    assert what in str(e.value) and _one_line(e.value) and isinstance(e.value, PompError)


# ---------------------------------------------------------------------------------- gt / noisy


def test_gt_reports_the_target_boxes_best_first(scene):
    det = parse_detector("gt", scene)
    assert isinstance(det, GroundTruthDetector)
    name = scene.images[0].name
    dets = det.detect(name, frozenset({COKE}))
    assert len(dets) == 4 and all(d.instance_id == COKE and d.score == 1.0 for d in dets)
    assert det.detect(name, frozenset({TAPATIO})) == []
    assert len(det.detect(name, frozenset(SOFTSOAP))) == 4
    assert dets[0].row() == (0.0, 10.0, 8.0, 30.0, COKE, 1.0)


def _all_rows(det, scene, target, frames=None):
    return {f: [d.row() + (d.relabelled_from,) for d in det.detect(f, target)] for f in frames or [im.name for im in scene.images]}


def _counts(det, scene, target):
    kept = fps = 0
    for im in scene.images:
        for d in det.detect(im.name, target):
            fps += d.relabelled_from is not None
            kept += d.relabelled_from is None
    return kept, fps


# 144 images: per target 4 coke boxes and 4 softsoap boxes an image, 2 background boxes.
N_IMAGES = 144


@pytest.mark.parametrize("target", [frozenset({COKE}), frozenset(SOFTSOAP)])
@pytest.mark.parametrize("ratio", [0.0, 0.2, 0.4, 0.6, 0.8])
def test_noisy_counts_are_exact_per_target_and_ratio(scene, target, ratio):
    """The paper's definition: exactly round(r N) of the target's N boxes go missing, and exactly
    round(r N) boxes of other instances (never background) are relabelled as the target."""
    n = 4 * N_IMAGES
    want = int(np.floor(ratio * n + 0.5))
    miss = parse_detector(f"noisy:miss={ratio},seed=5", scene)
    assert isinstance(miss, NoisyDetector)
    assert _counts(miss, scene, target) == (n - want, 0)
    fp = parse_detector(f"noisy:fp={ratio},seed=5", scene)
    assert _counts(fp, scene, target) == (n, want)
    assert fp.noisy_scene(target).n_target_boxes == n and fp.noisy_scene(target).n_relabelled == want
    for im in scene.images:
        for d in fp.detect(im.name, target):
            assert d.instance_id in target
            if d.relabelled_from is not None:
                assert d.relabelled_from not in target and d.relabelled_from != 0


def test_noisy_counts_cap_false_positives_at_the_boxes_there_are(scene):
    n_other = 4 * N_IMAGES  # softsoap boxes, the only non-background instances besides coke
    det = parse_detector("noisy:fp=1.0,seed=1", scene)
    assert _counts(det, scene, frozenset({COKE})) == (4 * N_IMAGES, n_other)


def test_noisy_counts_are_one_noisy_scene_per_target_and_seed(scene):
    """Same seed: the same detections whatever the order frames are asked in (every episode of a
    target meets the same noisy scene); another seed or another target: other draws."""
    t = frozenset({COKE})
    frames = [im.name for im in scene.images]
    a = parse_detector("noisy:miss=0.3,fp=0.4,seed=3", scene)
    b = parse_detector("noisy:seed=3,fp=0.4,miss=0.3", scene)
    ra = _all_rows(a, scene, t)
    assert ra == _all_rows(b, scene, t, list(reversed(frames)))
    assert ra == _all_rows(a, scene, t, frames[::2] + frames[1::2])
    assert ra != _all_rows(parse_detector("noisy:miss=0.3,fp=0.4,seed=4", scene), scene, t)
    soft = a.noisy_scene(frozenset(SOFTSOAP))
    coke = a.noisy_scene(t)
    assert {k for k in coke.relabelled} != {k for k in soft.relabelled} or coke.removed != soft.removed


def test_noisy_counts_larger_ratios_keep_the_smaller_subsets(scene):
    t = frozenset({COKE})
    drawn = [parse_detector(f"noisy:miss={r},fp={r},seed=9", scene).noisy_scene(t) for r in (0.2, 0.4, 0.8)]
    for small, large in zip(drawn, drawn[1:]):
        assert small.removed <= large.removed
        assert {(f, k) for f, ks in small.relabelled.items() for k in ks} <= {(f, k) for f, ks in large.relabelled.items() for k in ks}


def test_noisy_per_box_is_deterministic_per_seed_and_frame(scene):
    a = parse_detector("noisy:miss=0.5,fp=0.5,seed=3,model=per-box", scene)
    b = parse_detector("noisy:model=per-box,seed=3,fp=0.5,miss=0.5", scene)
    c = parse_detector("noisy:miss=0.5,fp=0.5,seed=4,model=per-box", scene)
    assert isinstance(a, PerBoxNoisyDetector)
    t = frozenset({COKE})
    frames = [im.name for im in scene.images]
    ra = [[d.row() for d in a.detect(f, t)] for f in frames]
    assert ra == [[d.row() for d in b.detect(f, t)] for f in frames]
    assert ra == [[d.row() for d in a.detect(f, t)] for f in reversed(frames)][::-1]  # order-independent
    assert ra != [[d.row() for d in c.detect(f, t)] for f in frames]


def test_noisy_per_box_rates_match_the_spec(scene):
    t = frozenset({COKE})
    det = parse_detector("noisy:miss=0.3,fp=0.2,seed=11,model=per-box", scene)
    kept = fps = 0
    for im in scene.images:
        dets = det.detect(im.name, t)
        fps += sum(d.relabelled_from is not None for d in dets)
        kept += sum(d.relabelled_from is None for d in dets)
        assert all(d.instance_id == COKE for d in dets)
        assert all(d.relabelled_from in SOFTSOAP for d in dets if d.relabelled_from is not None)  # background never
    n = len(scene.images) * 4  # 144 images x 4 target boxes, 4 other boxes
    assert abs(1 - kept / n - 0.3) < 0.06
    assert abs(fps / n - 0.2) < 0.06


@pytest.mark.parametrize("model", ["counts", "per-box"])
def test_noisy_without_noise_is_ground_truth(scene, model):
    t = frozenset({COKE})
    clean = parse_detector(f"noisy:miss=0,fp=0,seed=1,model={model}", scene)
    gt = parse_detector("gt", scene)
    assert all(clean.detect(im.name, t) == gt.detect(im.name, t) for im in scene.images)


def test_the_noise_model_enters_the_fingerprint():
    counts = parse_detector_spec("noisy:fp=0.2,seed=1")
    assert counts.options["model"] == "counts"
    assert counts.fingerprint() == parse_detector_spec("noisy:fp=0.2,seed=1,model=counts").fingerprint()
    assert counts.fingerprint() != parse_detector_spec("noisy:fp=0.2,seed=1,model=per-box").fingerprint()


@pytest.mark.parametrize("spec, what", [
    ("noisy:miss=1.5", "[0, 1]"),
    ("noisy:mis=0.2", "did you mean 'miss'"),
    ("noisy:model=perbox", "did you mean 'per-box'"),
    ("noisy:miss=abc", "not a float"),
    ("yolo:x", "unknown detector"),
    ("gt:extra", "no options"),
    ("file:", "needs a path"),
])
def test_bad_specs_are_one_line_config_errors(scene, spec, what):
    with pytest.raises(ConfigError) as e:
        parse_detector(spec, scene)
    assert what in str(e.value) and _one_line(e.value)


# ---------------------------------------------------------------------------------- file


def test_file_detector_reads_thresholds_and_clips(scene, tmp_path):
    a, b = scene.images[0].name, scene.images[1].name
    path = tmp_path / "dets.json"
    path.write_text(json.dumps({a: [[1.4, 2.6, 20.2, 5000, COKE, 0.9], [0, 0, 4, 4, COKE, 0.3], [0, 0, 9, 9, 22, 0.99]], b: []}))
    det = parse_detector(f"file:{path}", scene)
    assert isinstance(det, FileDetector)
    dets = det.detect(a, frozenset({COKE}))
    assert [d.row() for d in dets] == [(1.0, 3.0, 20.0, float(scene.intrinsics.height - 1), COKE, 0.9)]
    low = parse_detector(f"file:{path},threshold=0.2", scene)
    assert [d.score for d in low.detect(a, frozenset({COKE}))] == [0.9, 0.3]
    assert det.detect(b, frozenset({COKE})) == [] and det.detect(scene.images[2].name, frozenset({COKE})) == []


@pytest.mark.parametrize("content, what", [
    ("[1, 2]", "expected an object"),
    ("{not json", "not valid JSON"),
    ('{"IMG": [[0, 0, 1, 1, 5, 0.5]]}', "'IMG' is not an image"),
    ('{"@": [[0, 0, 1, 1, 5]]}', "expected 6 finite numbers"),
    ('{"@": [[0, 0, 1, 1, 5.5, 0.5]]}', "instance_id"),
    ('{"@": [[5, 0, 1, 1, 5, 0.5]]}', "xmin <= xmax"),
    ('{"@": [[0, 0, 1, "1", 5, 0.5]]}', "expected 6 finite numbers"),
    ('{"@": {"bounding_boxes": []}}', "expected a list"),
])
def test_file_detector_schema_errors_name_file_and_entry(scene, tmp_path, content, what):
    path = tmp_path / "bad.json"
    path.write_text(content.replace("@", scene.images[0].name))
    with pytest.raises(DataError) as e:
        parse_detector(f"file:{path}", scene)
    assert what in str(e.value) and str(path) in str(e.value) and _one_line(e.value)


def test_missing_detections_file(scene, tmp_path):
    with pytest.raises(DataError, match="not found"):
        parse_detector(f"file:{tmp_path / 'nope.json'},threshold=0.1", scene)


# ---------------------------------------------------------------------------------- torchscript


def _scripted_model(path, box=(1.0, 2.0, 12.0, 9.0), instance_id=COKE, score=0.8):
    torch = pytest.importorskip("torch")

    class Fixed(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.row = torch.tensor([[box[0], box[1], box[2], box[3], float(instance_id), score],
                                     [0.0, 0.0, 3.0, 3.0, 22.0, 0.95]])

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            assert x.dim() == 4 and x.shape[1] == 3
            return self.row + 0.0 * x.mean()

    torch.jit.script(Fixed()).save(str(path))
    return path


def test_torchscript_detector_runs_once_per_frame(rgb_scene, tmp_path):
    model = _scripted_model(tmp_path / "m.pt")
    det = parse_detector(f"torchscript:{model},threshold=0.5,device=cpu", rgb_scene, cache_dir=tmp_path / "cache")
    assert isinstance(det, TorchScriptDetector)
    names = [im.name for im in rgb_scene.images[:3]]
    for _ in range(2):
        for n in names:
            dets = det.detect(n, frozenset({COKE}))
            assert [d.row() for d in dets] == [(1.0, 2.0, 12.0, 9.0, COKE, pytest.approx(0.8))]
    assert det.forward_calls == 3
    assert len(list(det.cache_dir.glob("*.json"))) == 3
    assert det.cache_dir.name.startswith(det.model_sha256[:16])
    # A new detector (a new run) on the same cache reads the disk and never runs the model.
    again = parse_detector(f"torchscript:{model}", rgb_scene, cache_dir=tmp_path / "cache")
    assert [d.row() for d in again.detect(names[0], frozenset(SOFTSOAP))] == [(0.0, 0.0, 3.0, 3.0, 22, pytest.approx(0.95))]
    assert again.forward_calls == 0


def test_torchscript_forward_is_not_called_twice(rgb_scene, tmp_path, monkeypatch):
    model = _scripted_model(tmp_path / "m.pt")
    det = parse_detector(f"torchscript:{model},device=cpu", rgb_scene, cache_dir=tmp_path / "c")
    calls = []
    real = det._run
    monkeypatch.setattr(det, "_run", lambda name: calls.append(name) or real(name))
    name = rgb_scene.images[0].name
    for _ in range(3):
        det.detect(name, frozenset({COKE}))
    assert calls == [name]


def test_torchscript_input_is_rgb_in_unit_range(rgb_scene, tmp_path):
    torch = pytest.importorskip("torch")

    class Echo(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            # One box whose score is the image mean and whose id encodes H and W.
            return torch.stack([torch.tensor(0.0), torch.tensor(0.0), torch.tensor(float(x.shape[3] - 1)),
                                torch.tensor(float(x.shape[2] - 1)), torch.tensor(5.0), x.mean()]).reshape(1, 6)

    path = tmp_path / "echo.pt"
    torch.jit.script(Echo()).save(str(path))
    det = parse_detector(f"torchscript:{path},threshold=0", rgb_scene, cache_dir=tmp_path / "c")
    im = rgb_scene.images[3]
    (d,) = det.detect(im.name, frozenset({5}))
    assert d.box_xyxy == (0.0, 0.0, 31.0, 23.0)
    assert d.score == pytest.approx(rgb_scene.load_rgb(im.name).mean() / 255.0, abs=1e-6)


@pytest.mark.parametrize("content", [b"", b"not a zip file at all", b"PK\x03\x04garbage"])
def test_torchscript_file_that_does_not_load(rgb_scene, tmp_path, content):
    path = tmp_path / "broken.pt"
    path.write_bytes(content)
    with pytest.raises(DataError) as e:
        parse_detector(f"torchscript:{path}", rgb_scene, cache_dir=tmp_path / "c")
    assert "not a loadable TorchScript model" in str(e.value) and _one_line(e.value)
    with pytest.raises(DataError, match="not found"):
        parse_detector(f"torchscript:{tmp_path / 'none.pt'}", rgb_scene)


def test_torchscript_bad_output_shape(rgb_scene, tmp_path):
    torch = pytest.importorskip("torch")

    class Bad(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return torch.zeros(2, 5)

    path = tmp_path / "bad.pt"
    torch.jit.script(Bad()).save(str(path))
    det = parse_detector(f"torchscript:{path}", rgb_scene, cache_dir=tmp_path / "c")
    with pytest.raises(DataError, match=r"expected a tensor \(N, 6\)"):
        det.detect(rgb_scene.images[0].name, frozenset({COKE}))


def _brightness_model(path):
    """A model whose box depends on the frame: xmin = 10 x the mean intensity (in [0, 1])."""
    torch = pytest.importorskip("torch")

    class Bright(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.rest = torch.tensor([0.0, 5.0, 5.0, float(COKE), 0.9])

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            m = (x.mean() * 10.0).reshape(1)
            row = torch.cat([m, self.rest])
            row[2] = row[2] + m[0]
            return row.reshape(1, 6)

    torch.jit.script(Bright()).save(str(path))
    return path


def test_torchscript_cache_is_keyed_by_frame_content_not_scene_name(tmp_path):
    """The issue's probe: two scenes with the same folder name must not share cached boxes."""
    import cv2

    model = _brightness_model(tmp_path / "bright.pt")
    dark = write_box_scene(tmp_path / "a" / "Home_901_1", n_positions=1, rgb_size=(32, 24))
    light = write_box_scene(tmp_path / "b" / "Home_901_1", n_positions=1, rgb_size=(32, 24))
    for f in (light / "jpg_rgb").iterdir():
        cv2.imwrite(str(f), np.full((24, 32, 3), 200, dtype=np.uint8))
    cache = tmp_path / "cache"
    a = parse_detector(f"torchscript:{model},threshold=0.5,device=cpu", load_scene(dark), cache_dir=cache)
    name = load_scene(dark).images[3].name
    xa = a.detect(name, frozenset({COKE}))[0].box.xmin
    b = parse_detector(f"torchscript:{model},threshold=0.5,device=cpu", load_scene(light), cache_dir=cache)
    xb = b.detect(name, frozenset({COKE}))[0].box.xmin
    assert b.forward_calls == 1 and xb != xa
    assert xb == round(10 * 200 / 255)
