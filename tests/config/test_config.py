"""Configs: YAML + overrides resolve; bad keys, types and values fail early, naming the key."""

import pytest
import yaml
from conftest import config_path

from hebbvision.config import Config, ConfigError, load_config, save_config

CONFIGS = [config_path("forest"), config_path("house"), config_path("smoke")]


@pytest.mark.parametrize("path", CONFIGS)
def test_shipped_configs_load(path):
    assert isinstance(load_config(path), Config)


def test_overrides_reach_nested_fields():
    cfg = load_config(
        config_path("forest"),
        ["--dynamics.dt", "0.005", "--run.seed", "7", "--dynamics.inertia", "[1e-12, 2e-12, 3e-12]"],
    )
    assert cfg.dynamics.dt == 0.005 and cfg.run.seed == 7
    assert cfg.dynamics.inertia_matrix().diagonal().tolist() == [1e-12, 2e-12, 3e-12]


@pytest.mark.parametrize(
    ("overrides", "pattern"),
    [
        (["--dynamics.mass", "-1"], r"dynamics\.mass = -1\.0 is not allowed: a mass > 0 kg"),
        (["--dynamics.dt", "0"], r"dynamics\.dt = 0\.0 is not allowed: a time step > 0 s"),
        (["--dynamics.inertia", "[1, -2, 3]"], r"dynamics\.inertia = \[1\.0, -2\.0, 3\.0\].*positive"),
        (["--dynamics.mass", "heavy"], r"(?s)dynamics\.mass.*float.*heavy"),
        (["--dynamics.order", "third"], r"(?s)dynamics\.order.*second.*first.*third"),
        (["--dynamics.mas", "1"], r"unrecognized arguments: --dynamics\.mas"),
        (["--run.device", "tpu"], r"run\.device = 'tpu'"),
        (["--animation.fps", "0"], r"animation\.fps = 0 is not allowed: an integer in \[1, 120\]"),
        (["--animation.format", "avi"], r"(?s)animation\.format.*mp4.*gif"),
        (["--env.termination_reward", "5"], r"env\.termination_reward = 5\.0 is not allowed: a reward <= 0"),
    ],
)
def test_bad_values_name_key_value_and_allowed(overrides, pattern):
    with pytest.raises(ConfigError, match=pattern):
        load_config(config_path("smoke"), overrides)


def test_unknown_key_in_yaml(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("dynamics:\n  masss: 1.0\n")
    with pytest.raises(ConfigError, match="masss"):
        load_config(path)


def test_saved_config_round_trips(tmp_path):
    cfg = load_config(config_path("forest"), ["--dynamics.dt", "0.02"])
    path = save_config(cfg, tmp_path / "run" / "config.yaml")
    assert load_config(path) == cfg
    assert yaml.safe_load(path.read_text())["dynamics"]["dt"] == 0.02
    assert not list(path.parent.glob(".*.tmp"))  # the atomic write left no temp file
