"""The detector model (per-frame miss / false-positive probabilities), its model files and
``pomp-data calibrate-detector``."""

from __future__ import annotations

import json
import math

import pytest
from click.testing import CliRunner

from common.errors import ConfigError, DataError
from mapping.avd import load_scene
from pipelines.cli.data import command as data_command
from pipelines.episode.detectors import EXACT, UNCALIBRATED, DetectorModel, detector_model, parse_detector, planner_detector_config
from pipelines.episode.detectors.calibrate import calibrate_detector, measure
from pipelines.episode.detectors.model import RateEstimate, wilson_interval
from pipelines.episode.detectors.model_file import read_model_file
from pipelines.episode.detectors.parse import parse_detector_spec
from pipelines.episode.detectors.rates import declared_model, expected_errors, present_targets
from planning.config import DetectorModelConfig
from tests.pipelines.scenes import COKE, SOFTSOAP, write_box_scene

TARGETS = (COKE,) + SOFTSOAP
NAMES = ("coca_cola_glass_bottle",) + tuple(f"softsoap_{k}" for k in SOFTSOAP)


def _one_line(exc: BaseException) -> bool:
    return "\n" not in str(exc) and str(exc) != ""


def _one_box(i, name):
    """Frame i shows exactly one box, of target i % 4: every target is in a quarter of the frames,
    and a frame that does not show a target has exactly one other box (k = 1 or m = 1)."""
    x = 10 + (i % 7)
    return [[x, 20, x + 30, 60, TARGETS[i % 4], 1]]


def _one_box_scene(root, n_positions):
    scene_dir = write_box_scene(root, n_positions=n_positions, boxes_per_image=_one_box)
    (scene_dir / "present_instance_names.txt").write_text("".join(f"{n}\n" for n in NAMES))
    return scene_dir


@pytest.fixture(scope="module")
def one_box_scene(tmp_path_factory):
    """200 positions x 12 views = 2400 frames, one box each (see `_one_box`)."""
    return _one_box_scene(tmp_path_factory.mktemp("calib") / "Home_903_1", 200)


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    """The same with 2 positions (24 frames), for the error cases."""
    return _one_box_scene(tmp_path_factory.mktemp("calib_small") / "Home_904_1", 2)


# ------------------------------------------------------------------------------- the model


def test_wilson_interval_matches_the_published_values():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert RateEstimate(3, 12).rate == 0.25 and (RateEstimate(1, 2) + RateEstimate(2, 3)) == RateEstimate(3, 5)


def test_gt_is_exact_and_gives_the_planners_default(small_scene):
    det = parse_detector("gt", load_scene(small_scene))
    assert det.model is EXACT and detector_model(det, frozenset({COKE})) is EXACT
    assert planner_detector_config(det.model) == DetectorModelConfig()
    assert planner_detector_config(DetectorModel(0.2, 0.05)) == DetectorModelConfig(0.2, 0.05)


def test_the_planning_model_holds_a_sweeps_total_misses_just_inside_the_planners_bounds():
    from pipelines.episode.detectors import planning_model

    assert planning_model(DetectorModel(0.2, 0.05)) == DetectorModelConfig(0.2, 0.05)  # an informative model as it is
    held = planning_model(DetectorModel(1.0, 0.0, source="declared:counts,miss=1,fp=0"))
    assert held.miss_probability == pytest.approx(0.999) and held.false_positive_probability == 0.0
    both = planning_model(DetectorModel(0.7, 0.95))
    assert both.false_positive_probability == 0.9 and both.miss_probability == pytest.approx(0.099)


def test_an_uninformative_model_is_refused_by_the_planners_form():
    with pytest.raises(ConfigError) as e:
        planner_detector_config(DetectorModel(0.7, 0.4, source="calibrated:abc"))
    assert "carry no information" in str(e.value) and "calibrated:abc" in str(e.value) and _one_line(e.value)
    with pytest.raises(ValueError):
        DetectorModel(1.5, 0.0)


def test_per_box_rates_follow_the_formula():
    import numpy as np

    counts = np.array([[1, 0], [1, 3], [2, 1], [0, 0], [0, 2], [0, 5]])  # (k target boxes, m other boxes) per frame
    r, q = 0.3, 0.1
    e_miss, shows, e_fp, quiet = expected_errors(counts, "per-box", r, q)
    assert (shows, quiet) == (3, 3)
    assert e_miss == pytest.approx(r + r * 0.9**3 + r * r * 0.9)  # R^k (1 - Q)^m
    assert e_fp == pytest.approx(0 + (1 - 0.9**2) + (1 - 0.9**5))  # 1 - (1 - Q)^m


def test_counts_rates_are_the_hypergeometric_expectation():
    import numpy as np

    # N = 4 target boxes (M = round(0.5 * 4) = 2 dropped); O = 10 other boxes (F = round(0.5 * 4) = 2 relabelled).
    counts = np.array([[1, 0], [1, 2], [2, 0], [0, 3], [0, 5]])
    e_miss, shows, e_fp, quiet = expected_errors(counts, "counts", 0.5, 0.5)
    assert (shows, quiet) == (3, 2)
    none_of = lambda m: math.comb(10 - m, 2) / math.comb(10, 2)  # noqa: E731 - P(none of m relabelled)
    assert e_miss == pytest.approx(2 / 4 + 2 / 4 * none_of(2) + (2 / 4) * (1 / 3))
    assert e_fp == pytest.approx((1 - none_of(3)) + (1 - none_of(5)))


def test_noisy_detectors_declare_their_rates(one_box_scene):
    scene = load_scene(one_box_scene)
    assert [n for n, _ in present_targets(scene)] == sorted(NAMES)
    per_box = parse_detector("noisy:miss=0.3,fp=0.2,seed=4,model=per-box", scene)
    assert (per_box.model.miss_probability, per_box.model.false_positive_probability) == (pytest.approx(0.3), pytest.approx(0.2))
    counts = parse_detector("noisy:miss=0.3,fp=0.2,seed=4", scene)
    # 600 boxes per target: 180 dropped; 120 of the 1800 other boxes relabelled, each alone in its frame
    assert counts.model_for(frozenset({COKE})).miss_probability == pytest.approx(0.3)
    assert counts.model.false_positive_probability == pytest.approx(120 / 1800)
    assert counts.model.source.startswith("declared:counts") and detector_model(counts, frozenset({COKE})) == counts.model_for(frozenset({COKE}))
    assert declared_model(scene, "per-box", 0.0, 0.0).miss_probability == 0.0


# ------------------------------------------------------------------------------- calibration


@pytest.mark.parametrize("spec, miss, fp", [
    ("noisy:miss=0.3,fp=0.2,seed=4,model=per-box", 0.3, 0.2),  # one box a frame: per frame = per box
    ("noisy:miss=0.3,fp=0.2,seed=4", 0.3, 120 / 1800),  # counts: per frame, the declared rate
])  # fmt: skip
def test_calibrate_detector_recovers_the_rates_of_a_noisy_detector(one_box_scene, tmp_path, spec, miss, fp):
    out = tmp_path / "m.json"
    res = CliRunner().invoke(data_command, ["calibrate-detector", spec, str(one_box_scene), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert f"model written to {out}" in res.output
    model = read_model_file(out).pooled
    assert abs(model.miss_probability - miss) <= 0.03 and abs(model.false_positive_probability - fp) <= 0.03
    assert model.miss_estimate == RateEstimate(round(model.miss_probability * 2400), 2400)  # each frame shows one target
    assert model.false_positive_estimate.trials == 3 * 2400
    data = json.loads(out.read_text())
    lo, hi = data["samples"]["miss"]["interval_95"]
    assert lo < model.miss_probability < hi and hi - lo < 0.05
    assert data["pooling"] == "pooled" and data["detector"] == spec and len(data["scenes"]) == 1


def test_a_calibrated_file_detector_carries_the_model(one_box_scene, tmp_path):
    """Dump a noisy detector's output as a detections file, calibrate the file detector (a
    ``{scene}`` path), and read the model back through ``file:PATH,model=M.json``."""
    scene = load_scene(one_box_scene)
    noisy = parse_detector("noisy:miss=0.3,fp=0.2,seed=4,model=per-box", scene)
    dets = {im.name: [list(d.row()) for t in TARGETS for d in noisy.detect(im.name, frozenset({t}))] for im in scene.images}
    (tmp_path / f"{scene.name}.json").write_text(json.dumps(dets))
    spec = f"file:{tmp_path}/{{scene}}.json"
    cal = calibrate_detector(spec, [one_box_scene], per_target=True)
    assert cal.pooled.miss_estimate == sum((measure(noisy, scene, frozenset({t}))[0] for t in TARGETS), RateEstimate(0, 0))
    path = cal.write(tmp_path / "m.json")
    det = parse_detector(f"file:{tmp_path}/{scene.name}.json,model={path}", scene)
    assert det.model.miss_probability == cal.pooled.miss_probability and det.model.source.startswith("calibrated:")
    own = det.model_for(frozenset({COKE}))
    assert own == read_model_file(path).per_target["coca_cola_glass_bottle"] and own.miss_estimate.trials == 600
    group = det.model_for(frozenset(SOFTSOAP))  # a group: its instances' frames pooled
    assert group.miss_estimate.trials == 1800
    uncalibrated = parse_detector(f"file:{tmp_path}/{scene.name}.json", scene)
    assert uncalibrated.model is UNCALIBRATED and detector_model(uncalibrated, frozenset({COKE})) is UNCALIBRATED


def test_the_model_file_enters_the_fingerprint(tmp_path):
    (tmp_path / "d.json").write_text("{}")
    m = tmp_path / "m.json"
    m.write_text(json.dumps({"format": "pomp-detector-model", "version": 1, "miss_probability": 0.2, "false_positive_probability": 0.1}))
    plain = parse_detector_spec(f"file:{tmp_path}/d.json")
    with_model = parse_detector_spec(f"file:{tmp_path}/d.json,model={m}")
    assert "model_sha256" not in json.loads(plain.fingerprint())  # specs without a model keep their fingerprints
    first = with_model.fingerprint()
    assert first != plain.fingerprint() and with_model.model_path == m and with_model.options == plain.options
    m.write_text(json.dumps({"format": "pomp-detector-model", "version": 1, "miss_probability": 0.3, "false_positive_probability": 0.1}))
    assert parse_detector_spec(f"file:{tmp_path}/d.json,model={m}").fingerprint() != first
    moved = tmp_path / "elsewhere.json"
    moved.write_bytes(m.read_bytes())
    assert parse_detector_spec(f"file:{tmp_path}/d.json,threshold=0.5,model={moved}").fingerprint() == parse_detector_spec(
        f"file:{tmp_path}/d.json,model={m}").fingerprint()
    ts = parse_detector_spec(f"torchscript:{tmp_path}/x.pt,device=cpu,model={m}")
    assert ts.model_path == m and ts.options == {"threshold": 0.5, "device": "cpu"}


GOOD = {"format": "pomp-detector-model", "version": 1, "miss_probability": 0.2, "false_positive_probability": 0.1}


@pytest.mark.parametrize("content, what", [
    (None, "detector model file not found"),
    ("{not json", "not valid JSON"),
    ("[]", "expected a JSON object"),
    (GOOD | {"format": "other"}, "not a detector model file"),
    (GOOD | {"version": 7}, "version 7 is not supported"),
    ({k: v for k, v in GOOD.items() if k != "miss_probability"}, "has no 'miss_probability'"),
    (GOOD | {"miss_probability": 1.5}, "expected a probability in [0, 1]"),
    (GOOD | {"false_positive_probability": "low"}, "expected a probability in [0, 1]"),
    (GOOD | {"miss_probabilty": 0.2}, "did you mean 'miss_probability'"),
    (GOOD | {"samples": {"miss": {"events": 5, "trials": 3}, "false_positive": {"events": 0, "trials": 1}}}, "0 <= events <= trials"),
    (GOOD | {"pooling": "per-target"}, "lists no instance"),
])  # fmt: skip
def test_a_bad_or_absent_model_file_is_a_one_line_error(small_scene, tmp_path, content, what):
    (tmp_path / "d.json").write_text("{}")
    m = tmp_path / "m.json"
    if content is not None:
        m.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(DataError) as e:
        parse_detector(f"file:{tmp_path}/d.json,model={m}", load_scene(small_scene))
    assert what in str(e.value) and str(m) in str(e.value) and _one_line(e.value)
    res = CliRunner().invoke(data_command, ["calibrate-detector", f"file:{tmp_path}/d.json,model={m}", str(small_scene), "-o", str(tmp_path / "o.json")])
    assert res.exit_code == 1 and res.output.count("\n") == 1 and what in res.output
    assert not (tmp_path / "o.json").exists()


def test_bad_model_options_and_scenes_are_one_line_errors(small_scene, tmp_path):
    with pytest.raises(ConfigError, match="model= needs the path"):
        parse_detector_spec(f"file:{tmp_path}/d.json,model=")
    with pytest.raises(DataError) as e:  # not an option, so part of the path (a comma may be in a file name)
        parse_detector(f"file:{tmp_path}/d.json,modle=m.json", load_scene(small_scene))
    assert "d.json,modle=m.json: detections file not found" in str(e.value) and _one_line(e.value)
    res = CliRunner().invoke(data_command, ["calibrate-detector", "gt", str(tmp_path / "nowhere"), "-o", str(tmp_path / "o.json")])
    assert res.exit_code == 1 and res.output.startswith("Error:") and res.output.count("\n") == 1
    res = CliRunner().invoke(data_command, ["calibrate-detector", "gt", str(small_scene), "-o", str(tmp_path / "o.json"), "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["miss_probability"] == 0.0


def test_calibrating_on_the_tiny_apartment_agrees_with_the_declared_model(tiny_scene, tmp_path):
    """On a synthetic apartment (three targets, several boxes a frame) the measured per-frame rates
    of a per-box noisy detector hold its declared ones inside their 95 % intervals."""
    spec = "noisy:miss=0.3,fp=0.2,seed=4,model=per-box"
    out = tmp_path / "m.json"
    res = CliRunner().invoke(data_command, ["calibrate-detector", spec, str(tiny_scene), "-o", str(out), "--per-target"])
    assert res.exit_code == 0, res.output
    measured = read_model_file(out)
    declared = parse_detector(spec, load_scene(tiny_scene)).model
    for est, p in ((measured.pooled.miss_estimate, declared.miss_probability), (measured.pooled.false_positive_estimate, declared.false_positive_probability)):
        lo, hi = est.interval_95
        assert lo <= p <= hi
    assert measured.pooling == "per-target" and len(measured.per_target) == 3


def test_declared_counts_rates_match_what_the_counts_detector_does_on_home_001_2():
    """Real clutter (up to ten other boxes a frame): the hypergeometric expectation against the
    frames of one seed's draw, pooled over the 20 present instances."""
    from mapping.datasets import default_avd_root

    root = default_avd_root()
    if not (root / "Home_001_2").is_dir():
        pytest.skip(f"real AVD metadata not found at {root} (set POMP_AVD_ROOT)")
    scene = load_scene(root / "Home_001_2")
    for spec in ("noisy:fp=0.8,seed=9", "noisy:miss=0.4,fp=0.4,seed=9"):
        det = parse_detector(spec, scene)
        miss = fp = RateEstimate(0, 0)
        for _, ids in present_targets(scene):
            m, f = measure(det, scene, ids)
            miss, fp = miss + m, fp + f
        assert abs(miss.rate - det.model.miss_probability) <= 0.03 and abs(fp.rate - det.model.false_positive_probability) <= 0.03
