"""The method registry: a method is one module that registers itself.

The plug-in below is the whole of a new method: one module (`SPIN_MODULE`), found through the
``pomp.methods`` entry-point group of an installed distribution (a ``*.dist-info`` folder on the
path, as pip writes it). It then runs through `pomp-run` and `pomp-eval`, and `table.md` names it
by its label, with nothing else in the toolkit edited."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipelines.episode import registry
from tests.avd_fixtures import starts_by_name

SPIN_MODULE = '''
"""``spin``: turn on the spot until the target is in the frame, then stop."""
import numpy as np

from pipelines.episode.policy import STOP, Decision
from pipelines.episode.registry import Method, register


class Spin:
    docker = None

    def __init__(self, ctx):
        self.ctx = ctx
        self.sees = False

    def perceive(self, step, pose, image, detections):
        self.sees = bool(detections)
        return None

    def phase(self):
        return "search"

    def decide(self, pose, at_end):
        if self.sees or at_end:
            return STOP
        return Decision(self.ctx.actions.index("rotate_cw"))

    def after_move(self, action, next_pose, next_observation):
        pass

    def belief(self):
        return None

    def belief_entropy(self):
        return None

    def evidence(self):
        return None


register(Method("spin", "Spin in place", (200, 30, 30), settings=(), make_policy=Spin))
'''


def _install_plugin(root: Path) -> Path:
    """The plug-in as pip would install it: its module and its distribution's entry point."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "pomp_spin_method.py").write_text(SPIN_MODULE)
    dist = root / "pomp_spin-0.1.dist-info"
    dist.mkdir(exist_ok=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: pomp-spin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[pomp.methods]\nspin = pomp_spin_method\n")
    return root


def _command(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def test_the_built_in_methods_register_themselves():
    names = registry.names()
    assert names[:4] == ("random", "partial-pomp", "pomp", "pomp-online")
    assert registry.label("pomp-online") == "POMP, online map"
    assert len({m.colour for m in registry.methods()}) == len(names)  # every method its own colour
    with pytest.raises(Exception, match="not one of"):
        registry.method("no-such-method")


def test_a_second_method_of_the_same_name_is_refused():
    pomp = registry.method("pomp")
    with pytest.raises(Exception, match="registered twice"):
        registry.register(registry.Method("pomp", "x", (0, 0, 0), (), make_policy=lambda ctx: None))
    assert registry.method("pomp") is pomp


@pytest.mark.slow
def test_a_method_in_one_new_file_runs_through_pomp_run_and_pomp_eval(tiny_scene, tiny_bundle, tmp_path):
    plugin = _install_plugin(tmp_path / "site")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin), os.environ.get("PYTHONPATH", "")])}
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    run = subprocess.run([_command("pomp-run"), str(tiny_bundle), "--target", target, "--start", starts[0], "--method", "spin",
                          "--no-rrd", "-o", str(tmp_path / "run")], env=env, capture_output=True, text=True)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "run" / "episode.json").is_file()
    report = tmp_path / "eval"
    ev = subprocess.run([_command("pomp-eval"), str(tiny_bundle), "--protocol", "avdb", "--methods", "spin,random", "--episodes", "3",
                         "--workers", "1", "--no-rrd", "--no-progress", "-o", str(report)], env=env, capture_output=True, text=True)  # fmt: skip
    assert ev.returncode == 0, ev.stderr
    table = (report / "table.md").read_text()
    assert "| Spin in place |" in table and "| Random walk |" in table
    rows = (report / "episodes.csv").read_text()
    assert ",spin," in rows
    # without the plug-in on the path the method is unknown, in one line
    gone = subprocess.run([_command("pomp-run"), str(tiny_bundle), "--target", target, "--method", "spin", "-o", str(tmp_path / "r2")],
                          capture_output=True, text=True)  # fmt: skip
    assert gone.returncode == 2 and "'spin' is not a method" in gone.stderr
