"""Configs load, dump and refuse nonsense with a clear message."""

from __future__ import annotations

import pytest

from rnbf_cli.config import Config
from rnbf_cli.errors import EXIT_INPUT, EXIT_USAGE, ConfigError

from conftest import error_line


def test_defaults_follow_the_paper_and_isdf():
    c = Config()
    assert (c.model.hidden_layers, c.model.hidden_dim, c.model.embed_freqs) == (4, 256, 6)
    assert c.loss.near_surface == "huber" and c.loss.huber_delta == 0.05
    assert c.sampling.bounds == "pc" and c.sampling.n_strat + c.sampling.n_surf == 27
    assert c.train.clock == "simulated" and c.train.rate == 10.0
    from rnbf_cli.sdf.model import SDFModel

    assert SDFModel(c.model).embed.out_dim == 297


def test_yaml_round_trip(tmp_path):
    c = Config()
    c.loss.near_surface = "l1"
    c.train.seed = 7
    c.dump(tmp_path / "c.yaml")
    assert Config.load(tmp_path / "c.yaml").to_dict() == c.to_dict()


@pytest.mark.parametrize(
    "key,value,needle",
    [
        ("loss.huber_delta", -0.1, "huber_delta"),
        ("sampling.rays_per_frame", 0, "rays_per_frame"),
        ("loss.near_surface", "l3", "near_surface 'l3'"),
        ("train.clock", "sundial", "sundial"),
        ("floor.method", "magic", "magic"),
    ],
)
def test_bad_values_are_refused(key, value, needle):
    c = Config()
    c.set(key, value)
    with pytest.raises(ConfigError, match=needle):
        c.validate()


def test_keys_set_one_by_one_are_validated_together():
    c = Config()
    c.set("model.hidden_layers", 2)  # alone this leaves concat_layer (2) out of range ...
    c.set("model.concat_layer", 1)  # ... which the next key fixes
    c.validate()
    with pytest.raises(ConfigError, match="unknown config key 'model.width'"):
        c.set("model.width", 3)


def test_unknown_keys_are_refused():
    with pytest.raises(ConfigError, match="unknown config key 'loss.hubber'"):
        Config.from_dict({"loss": {"hubber": 1}})
    with pytest.raises(ConfigError, match="unknown config section"):
        Config.from_dict({"losses": {}})


def test_cli_refuses_bad_configs(cli, fixture_dataset, tmp_path):
    for args, needle in (
        (("--huber-delta", -1), "huber_delta"),
        (("--set", "sampling.rays_per_frame=0"), "rays_per_frame"),
        (("--loss", "l3"), "l3"),
    ):
        line = error_line(cli("train", fixture_dataset, "--out", tmp_path / "r", *args, expect=EXIT_USAGE))
        assert needle in line
        assert not (tmp_path / "r").exists()


def test_dataset_without_usable_depth(cli, fixture_dataset, tmp_path):
    line = error_line(
        cli(
            "train",
            fixture_dataset,
            "--out",
            tmp_path / "r",
            "--set",
            "sampling.max_depth=0.08",
            "--max-updates",
            3,
            expect=EXIT_INPUT,
        )
    )
    assert "no frame has valid depth" in line


def test_train_refuses_to_overwrite(cli, fixture_dataset, tmp_path):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "keep.txt").write_text("mine")
    line = error_line(cli("train", fixture_dataset, "--out", tmp_path / "r", expect=4))
    assert "--force" in line and (tmp_path / "r" / "keep.txt").exists()
