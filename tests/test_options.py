"""Settings as dataclasses: checked values, configs read back, options made from fields."""

import argparse
import dataclasses

import pytest

from goalgebra.options import (
    add_options,
    comparable,
    from_dict,
    from_preset,
    overrides,
    setting,
    validate,
)


@dataclasses.dataclass(frozen=True)
class Example:
    rate: float = setting(0.1, "a rate", above=0)
    count: int = setting(3, "a count", minimum=1)
    mode: str = setting("a", "a mode", choices=("a", "b"))
    flag: bool = setting(False, "a flag")
    prior: float | None = setting(None, "an optional prior")
    names: list[str] = setting(help="some names", choices=("x", "y"), factory=lambda: ["x"])

    def __post_init__(self):
        validate(self)


@pytest.mark.parametrize("bad, message", [
    ({"rate": 0.0}, "'rate' must be above 0"),
    ({"rate": float("nan")}, "'rate' cannot be nan"),
    ({"count": 0}, "'count' must be at least 1"),
    ({"count": 2.5}, "'count' cannot be 2.5"),
    ({"count": True}, "'count' cannot be True"),
    ({"mode": "c"}, "'mode' cannot be 'c'; choose from a, b"),
    ({"flag": "yes"}, "'flag' cannot be 'yes'"),
    ({"prior": "high"}, "'prior' cannot be 'high'"),
    ({"names": ["z"]}, "'names' cannot be"),
])
def test_bad_values_are_named(bad, message):
    with pytest.raises(ValueError, match=message):
        Example(**bad)


def test_a_saved_config_reads_back_and_a_bad_one_is_named():
    config = Example(rate=0.5, names=["y"])
    assert from_dict(Example, dataclasses.asdict(config), "x") == config
    with pytest.raises(ValueError, match="unknown setting 'speed'"):
        from_dict(Example, {"speed": 1}, "x")
    with pytest.raises(ValueError, match="not a settings object"):
        from_dict(Example, [1, 2, 3], "x")


def test_options_override_only_the_fields_given():
    parser = argparse.ArgumentParser()
    add_options(parser, Example, Example(count=7))
    assert overrides(parser.parse_args([]), Example) == {}
    args = parser.parse_args(["--rate", "0.2", "--flag", "--prior", "none", "--names", "x,y"])
    assert overrides(args, Example) == {"rate": 0.2, "flag": True, "prior": None,
                                        "names": ["x", "y"]}
    assert "(default: 7)" in parser.format_help()  # the preset's value, not the class's


PRESETS = {"plain": Example(), "fast": Example(rate=0.9, count=1)}


def test_a_preset_with_overrides_keeps_the_rest_and_checks_what_changes():
    assert from_preset(PRESETS, "fast", count=4) == Example(rate=0.9, count=4)
    assert from_preset(PRESETS, "plain") is PRESETS["plain"]
    with pytest.raises(ValueError, match="'count' must be at least 1"):
        from_preset(PRESETS, "fast", count=0)
    with pytest.raises(ValueError, match="unknown preset 'slow'; choose from plain, fast"):
        from_preset(PRESETS, "slow")


def test_every_preset_of_every_stage_is_a_frozen_config():
    from goalgebra.experiments.baseline import PRESETS as BASELINE
    from goalgebra.experiments.reproduce import PRESETS as REPRODUCE
    from goalgebra.experiments.serial import PRESETS as SERIAL
    from goalgebra.values.dqn import PRESETS as DQN

    for presets in (BASELINE, REPRODUCE, SERIAL, DQN):
        for name, config in presets.items():
            assert dataclasses.is_dataclass(config) and config.__dataclass_params__.frozen, name
            with pytest.raises(dataclasses.FrozenInstanceError):
                config.seed = 1


@dataclasses.dataclass(frozen=True)
class Nested:
    inner: Example | None = setting(None, "an optional nested config")

    def __post_init__(self):
        validate(self)


def test_a_union_of_a_config_and_none_checks_the_config():
    assert from_dict(Nested, {"inner": None}, "x") == Nested()
    assert from_dict(Nested, {"inner": {"count": 2}}, "x") == Nested(Example(count=2))
    with pytest.raises(ValueError, match="'count' must be at least 1"):
        from_dict(Nested, {"inner": {"count": 0}}, "x")
    with pytest.raises(ValueError, match="'inner' must be a Example"):
        Nested(inner=3)


def test_a_config_saved_before_a_setting_was_added_reads_back_at_its_old_value():
    from goalgebra.translators.pretrain import PretrainConfig

    @dataclasses.dataclass(frozen=True)
    class Later:  # a config whose default today is not the old value (on every machine)
        count: int = setting(3, "a count")
        precision: str = setting("bf16", "a precision")
    assert from_dict(Later, {"count": 2}, "saved") == Later(count=2, precision="fp32")
    now = PretrainConfig(precision="bf16")
    saved = {k: v for k, v in dataclasses.asdict(now).items() if k != "precision"}
    assert from_dict(PretrainConfig, saved, "saved").precision == "fp32"
    assert comparable(saved) == comparable({**saved, "precision": "fp32"})
    assert comparable(saved) != comparable({**saved, "precision": "bf16"})
    assert comparable({"a": {"precision": "fp32", "b": 1}}) == {"a": {"b": 1}}  # at any depth
