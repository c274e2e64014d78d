"""Every config field refuses a wrongly typed and an out-of-range value through `--set`, with exit 2
and one line naming the key and what it expects (the check lives in Config.validate alone)."""

from __future__ import annotations

import typing

import pytest

from rnbf_cli.config import Config
from rnbf_cli.errors import EXIT_USAGE

from conftest import error_line


def wrong_type(tp) -> str:
    """A value of another type, as YAML text on the command line."""
    if typing.get_origin(tp) is list:
        return "abc"
    return {bool: "maybe", int: "12.5", float: "abc", str: "[1, 2]"}[tp]


def out_of_range(tp, meta) -> list[str]:
    """Values of the right type that the field's range or choices refuse."""
    if meta.get("choices"):
        return ["nonsense"]
    item = typing.get_args(tp)[0] if typing.get_origin(tp) is list else tp
    bad = []
    for key, delta in (("ge", -1), ("gt", 0), ("le", 1)):
        if meta.get(key) is not None:
            v = meta[key] + delta
            bad.append(str(int(v)) if item is int else repr(float(v)))
    if typing.get_origin(tp) is list:
        n = meta.get("length") or 3
        bad = [f"[{', '.join([b] * n)}]" for b in bad] + [f"[{', '.join(['1'] * (n + 1))}]"]
    if item is float and typing.get_origin(tp) is not list:
        bad.append(".nan")
    return bad


FIELDS = list(Config().fields())
EXTRA_TEXT = {"floor.up": ["sideways"], "train.device": ["gpu"]}  # text fields with their own grammar


def test_every_field_is_covered():
    keys = {k for k, _, _ in FIELDS}
    assert len(keys) == sum(len(Config().to_dict()[s]) for s in Config.sections())
    assert {"train.rate", "model.hidden_dim", "train.probe_offset", "train.fast", "floor.hsv_low"} <= keys


@pytest.mark.parametrize("key,tp,meta", FIELDS, ids=[k for k, _, _ in FIELDS])
def test_set_refuses_wrong_types_and_ranges(cli, fixture_dataset, tmp_path, key, tp, meta):
    values = [wrong_type(tp), ""] + out_of_range(tp, meta) + EXTRA_TEXT.get(key, [])
    for text in values:
        result = cli("train", fixture_dataset, "--out", tmp_path / "r", "--set", f"{key}={text}", expect=EXIT_USAGE)
        line = error_line(result)
        assert key in line and "expected" in line, (key, text, line)
        assert not (tmp_path / "r").exists()


def test_values_the_issue_named(cli, fixture_dataset, tmp_path):
    for item, needle in (
        ("train.rate=abc", "a number > 0"),
        ("model.hidden_dim=12.5", "an integer >= 1"),
        ("model.hidden_dim=1e12", "an integer"),
        ("train.rate=.nan", "a number"),
        ("train.probe_offset=1", "a list of 3 items"),
        ("train.fast=maybe", "true or false"),
        ("train.seed=1.5", "an integer"),
        ("model.hidden_layers=[1, 2]", "an integer"),
    ):
        line = error_line(cli("train", fixture_dataset, "--out", tmp_path / "r", "--set", item, expect=EXIT_USAGE))
        assert item.split("=")[0] in line and needle in line, line


def test_config_file_values_are_checked_the_same_way(tmp_path):
    from rnbf_cli.errors import ConfigError

    (tmp_path / "c.yaml").write_text("train:\n  rate: fast\n")
    with pytest.raises(ConfigError, match=r"c.yaml: train.rate 'fast': expected a number > 0"):
        Config.load(tmp_path / "c.yaml")
    (tmp_path / "l.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="a mapping of sections"):
        Config.load(tmp_path / "l.yaml")
    c = Config()
    c.set("sampling.rays_per_frame", 150)
    c.set("loss.huber_delta", 1)  # an int is a number: stored as float
    c.validate()
    assert isinstance(c.loss.huber_delta, float) and c.sampling.rays_per_frame == 150
