import ast
import dataclasses
import inspect

import pytest

from common.config import load_config
from common.errors import ConfigError
from planning import config as config_module
from planning.config import PlannerConfig, SearchConfig


def test_defaults_are_the_authors():
    cfg = PlannerConfig()
    assert cfg.rewards.found_reward == 1000 and cfg.rewards.step_reward == -1 and cfg.rewards.revisit_reward == -10
    assert cfg.search.gamma == 0.97 and cfg.search.n_simulations == 1024 and cfg.belief.n_particles == 1024
    assert cfg.actions == ("forward", "backward", "rotate_cw", "rotate_ccw")
    assert cfg.detector.miss_probability == 0 and cfg.detector.false_positive_probability == 0


def test_toml_file_and_dotted_overrides(tmp_path):
    f = tmp_path / "planner.toml"
    f.write_text('actions = ["forward", "rotate_cw"]\n[search]\nn_simulations = 64\n[detector]\nmiss_probability = 0.2\n')
    cfg = load_config(PlannerConfig, f, ["belief.kind=exact", "search.time_budget_s=0.5"])
    assert cfg.actions == ("forward", "rotate_cw")
    assert cfg.search.n_simulations == 64 and cfg.search.time_budget_s == 0.5
    assert cfg.detector.miss_probability == 0.2 and cfg.belief.kind == "exact"


def test_unknown_key_names_the_nearest():
    with pytest.raises(ConfigError, match="n_simulations"):
        load_config(PlannerConfig, None, ["search.n_simulation=3"])


@pytest.mark.parametrize(
    "override",
    ["search.gamma=1.5", "search.n_simulations=0", "detector.miss_probability=1.0", "belief.kind=magic",
     "actions=forward,jump", "belief.n_particles=0", "search.gamma=1.0"],
)  # fmt: skip
def test_invalid_values_are_config_errors(override):
    with pytest.raises(ConfigError):
        load_config(PlannerConfig, None, [override])


def test_every_field_has_a_docstring():
    tree = ast.parse(inspect.getsource(config_module))
    classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef)}
    for cls in (c for c in vars(config_module).values() if dataclasses.is_dataclass(c) and c.__module__ == config_module.__name__):
        body = classes[cls.__name__].body
        documented = {
            stmt.target.id
            for stmt, nxt in zip(body, body[1:])
            if isinstance(stmt, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
        }
        missing = {f.name for f in dataclasses.fields(cls)} - documented
        assert not missing, f"{cls.__name__}: fields without a docstring: {missing}"


def test_search_config_time_budget_validation():
    with pytest.raises(ValueError):
        SearchConfig(time_budget_s=0.0)
