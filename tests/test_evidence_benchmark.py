"""benchmarks/evidence.py, the table of issue 21: it runs end to end on a scene set it is given, and
where the real homes are absent it says so and exits non-zero."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "evidence.py"


def _run(args, env_extra, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT), **env_extra}
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=600)


def test_without_the_real_homes_it_says_so_and_exits_2(tmp_path):
    res = _run(["--work", str(tmp_path / "w")], {"POMP_AVD_ROOT": str(tmp_path / "nowhere" / "avd"), "POMP_AVD_VALIDATION_ROOT": ""}, tmp_path)
    assert res.returncode == 2 and res.stdout == ""
    assert "scene set 'tuning' needs Home_001_2 under" in res.stderr and "POMP_AVD_ROOT" in res.stderr
    res = _run(["--sets", "validation", "--work", str(tmp_path / "w")], {"POMP_AVD_VALIDATION_ROOT": str(tmp_path / "none")}, tmp_path)
    assert res.returncode == 2 and "scene set 'validation' needs" in res.stderr and str(tmp_path / "none") in res.stderr


def test_it_prints_the_table_and_a_json_line_for_a_given_set(tiny_bundle, tmp_path):
    res = _run(["--scene-set", f"tiny={tiny_bundle}", "--episodes", "1", "--workers", "1", "--declare", "2", "--work", str(tmp_path / "w")], {}, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.strip().splitlines()
    data = json.loads(lines[-1])
    row = data["rows"][0]
    assert data["seed"] == 9 and row["set"] == "tiny" and row["clean"]["episodes"] == 1
    assert all(row[k]["episodes"] == 1 for k in ("fp40", "fp80", "miss80", "paper_clean", "paper_miss80"))
    assert any(line.startswith("| tiny (1 per scene, 1) | rule |") for line in lines)
    assert [r["rule"] for r in data["rows"]] == ["rule", "declared ×2"] and data["rows"][1]["fp80"]["episodes"] == 1
    assert "--detector noisy:declare=2" in res.stderr
    assert "--set success_rule.max_centre_offset=0.5" in res.stderr and "--set evidence.enabled=false" in res.stderr


def test_the_view_miss_measurement_runs_on_a_bundle_and_refuses_a_folder_that_is_none(tiny_bundle, tmp_path):
    script = ROOT / "benchmarks" / "view_miss.py"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, str(script), str(tiny_bundle), "--frames-per-target", "2"], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    pooled = json.loads(res.stdout.strip().splitlines()[-1])["rows"][-1]
    assert pooled["scene"] == "pooled" and pooled["trials"] > 0 and 0.0 <= pooled["g"] <= 1.0
    bad = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert bad.returncode != 0 and "not a map bundle" in bad.stderr
