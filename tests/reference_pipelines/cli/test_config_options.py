"""The generated options: one per field of every section, parsed with the field's type, documented from the
dataclasses' docstrings."""

from __future__ import annotations

import argparse
import dataclasses

import pytest
from v2g.reference_pipelines.cli.config_options import (
    PIPELINE_SECTIONS,
    add_config_options,
    coerce_value,
    field_options,
    given_argv,
    given_options,
    option_for,
    parse_text,
)

from v2g import V2GConfig
from v2g.errors import ConfigError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cmd")
    add_config_options(p)
    return p


def _train_args(*extra: str) -> argparse.Namespace:
    return _parser().parse_args(list(extra))


def test_every_field_of_every_section_has_an_option_with_its_documentation() -> None:
    classes = {**PIPELINE_SECTIONS, "v2g": V2GConfig}
    expected = {f"{s}.{f.name}" for s, cls in classes.items() for f in dataclasses.fields(cls)}
    opts = field_options()
    assert {o.path for o in opts} == expected
    assert all(o.help for o in opts), [o.path for o in opts if not o.help]
    help_text = _parser().format_help()
    for o in opts:
        assert o.flag in help_text, o.flag
    assert option_for("densify.max_gaussians").flag == "--densify.max-gaussians"
    assert option_for("v2g.lambda_v2g").flag == "--v2g.lambda-v2g"
    # the default and the paper preset's value are in the help
    densify = option_for("densify.max_gaussians")
    assert "CPU-budget bound" in densify.help
    assert "default: 10_000; --preset paper: 6_000_000" in " ".join(help_text.split())


def test_values_are_parsed_with_the_field_type() -> None:
    assert parse_text(option_for("densify.max_gaussians"), "50_000") == 50_000
    assert parse_text(option_for("loop.lambda_ssim"), "0.3") == 0.3
    assert parse_text(option_for("init.method"), "random") == "random"
    for text, value in (("true", True), ("False", False), ("yes", True), ("off", False), ("1", True)):
        assert parse_text(option_for("loop.use_v2g"), text) is value
    assert parse_text(option_for("v2g.reference_width"), "none") is None
    assert parse_text(option_for("v2g.reference_width"), "480") == 480.0
    assert parse_text(option_for("loop.background"), ["1", "0.5", "0"]) == (1.0, 0.5, 0.0)
    assert parse_text(option_for("v2g.strides"), ["1"]) == (1,)


@pytest.mark.parametrize(
    ("path", "raw", "match"),
    [
        ("densify.max_gaussians", "many", "--densify.max-gaussians: expected an integer, got 'many'"),
        ("densify.max_gaussians", "1.5", "--densify.max-gaussians: expected an integer"),
        ("loop.lambda_ssim", "nan", "--loop.lambda-ssim: expected a finite number"),
        ("loop.use_v2g", "maybe", "--loop.use-v2g: expected true or false"),
        ("loop.background", ["1", "x", "0"], "--loop.background: expected 3 values, each a finite number"),
        ("v2g.strides", ["1", "two"], "--v2g.strides: expected one or more values, each an integer"),
        ("v2g.lambda_v2g", "none", "--v2g.lambda-v2g: expected a finite number, got 'none'"),
    ],
)
def test_a_value_that_does_not_parse_names_the_option(path: str, raw: str | list[str], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_text(option_for(path), raw)


def test_argparse_takes_the_options_and_keeps_their_text() -> None:
    args = _train_args(
        "--densify.max-gaussians", "500", "--loop.background", "1", "1", "1", "--v2g.strides", "1", "2"
    )
    assert given_options(args) == {
        "densify.max_gaussians": "500",
        "loop.background": ["1", "1", "1"],
        "v2g.strides": ["1", "2"],
    }
    assert given_argv(args) == [
        "--densify.max-gaussians",
        "500",
        "--loop.background",
        "1",
        "1",
        "1",
        "--v2g.strides",
        "1",
        "2",
    ]
    assert given_options(_train_args()) == {}  # a fresh dict per parse: nothing leaks between parses
    with pytest.raises(SystemExit):
        _train_args("--loop.background", "1", "1")  # a fixed-length tuple needs all its values


def test_json_values_are_type_checked() -> None:
    assert coerce_value(option_for("loop.background"), [1, 0, 0], "f") == (1.0, 0.0, 0.0)
    assert coerce_value(option_for("loop.lambda_ssim"), 1, "f") == 1.0
    assert coerce_value(option_for("v2g.edge_rtol"), None, "f") is None
    for path, value in (
        ("densify.max_gaussians", "5"),
        ("densify.max_gaussians", True),
        ("loop.use_v2g", 1),
        ("loop.background", [1, 0]),
        ("loop.lambda_ssim", None),
    ):
        with pytest.raises(ConfigError, match=f"expected {path} to be .*its option: {option_for(path).flag}"):
            coerce_value(option_for(path), value, "--config f.json")


def test_excluded_fields_and_the_v2g_section_can_be_left_out() -> None:
    p = argparse.ArgumentParser()
    add_config_options(p, v2g=False, exclude=("loop.use_v2g",))
    assert given_options(p.parse_args(["--loop.clip-frames", "5"])) == {"loop.clip_frames": "5"}
    for option in ("--loop.use-v2g", "--v2g.beta"):
        with pytest.raises(SystemExit):
            p.parse_args([option, "1"])
