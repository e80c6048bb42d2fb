"""Typed config: defaults, TOML files, dotted overrides, and errors that name the nearest key."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from common.config import canonical_json, config_hash, load_config, to_dict
from common.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    voxel_size_m: float = 0.02
    """TSDF voxel edge, metres."""
    band_m: tuple[float, float] = (0.95, 1.25)


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    steps: int = 10
    name: str = "x"
    flag: bool = False


def test_defaults_file_and_overrides(tmp_path):
    assert load_config(Outer) == Outer()
    f = tmp_path / "c.toml"
    f.write_text("steps = 3\n[inner]\nvoxel_size_m = 0.05\n")
    cfg = load_config(Outer, f, ["inner.band_m=[0.5, 1.5]", "flag=true", "name=hello"])
    assert cfg == Outer(Inner(0.05, (0.5, 1.5)), 3, "hello", True)


def test_unknown_keys_name_the_nearest():
    with pytest.raises(ConfigError, match="'inner.voxel_sise_m'.*did you mean 'inner.voxel_size_m'"):
        load_config(Outer, None, ["inner.voxel_sise_m=1"])


def test_unknown_key_in_file(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("stepz = 3\n")
    with pytest.raises(ConfigError, match="did you mean 'steps'"):
        load_config(Outer, f)


@pytest.mark.parametrize("override", ["steps=abc", "steps=1.5", "flag=maybe", "inner.band_m=[1]", "nokeyvalue"])
def test_bad_values(override):
    with pytest.raises(ConfigError):
        load_config(Outer, None, [override])


def test_hash_is_stable_and_sensitive():
    a, b = Outer(), Outer(steps=11)
    assert config_hash(a) == config_hash(Outer())
    assert config_hash(a) != config_hash(b)
    assert canonical_json(to_dict(a)).startswith('{"flag":false')
