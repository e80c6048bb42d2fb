"""The Ray executor gives the same episodes.csv as the local one (a local Ray of 2 CPUs)."""

from __future__ import annotations

import pytest

ray = pytest.importorskip("ray")

from pipelines.evaluation.config import EvalConfig, ExecutorConfig  # noqa: E402
from pipelines.evaluation.evaluate import evaluate  # noqa: E402
from tests.pipelines.test_eval import FakeProvenance, fake_infos, fake_runner  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ray_and_local_executors_write_the_same_episodes_csv(tmp_path, local_ray):
    kw = dict(methods=("pomp", "random"), episodes=3, seed=5, infos=fake_infos(), progress=False, runner=fake_runner, config=EvalConfig(executor=ExecutorConfig(chunk_size=2)), provenance=FakeProvenance())
    local = evaluate([], "avdb", tmp_path / "local", executor="local", workers=2, **kw)
    remote = evaluate([], "avdb", tmp_path / "ray", executor="ray", workers=2, **kw)
    assert remote.n_run == local.n_run == 12
    assert (tmp_path / "ray" / "episodes.csv").read_text() == (tmp_path / "local" / "episodes.csv").read_text()
    assert (tmp_path / "ray" / "results.json").read_text() == (tmp_path / "local" / "results.json").read_text()
