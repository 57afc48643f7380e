"""Configs from params sections: unknown keys, wrong types and bad values are refused by name."""

import math
from dataclasses import dataclass

import pytest

from pipeline.config_dicts import ConfigError, config_from_dict
from pipeline.engine.training_config import TrainConfig
from pipeline.errors import UserError


@dataclass
class Example:
    lam: float = 0.5
    sizes: tuple = (1, 2)


@dataclass
class Typed:
    count: int = 1
    rate: float = 0.1
    flag: bool = False
    name: str = "a"
    pair: tuple[int, int] = (1, 2)
    cap: int | None = None


def test_renames_and_lists_become_tuples():
    config = config_from_dict(Example, {"lambda": 0.6, "sizes": [3, 4]}, "loss", {"lambda": "lam"})
    assert config == Example(lam=0.6, sizes=(3, 4))


def test_unknown_key_names_section_and_key_and_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"'loss'.*'lamda'.*known: \['lambda', 'sizes'\]"):
        config_from_dict(Example, {"lamda": 0.6}, "loss", {"lambda": "lam"})


@pytest.mark.parametrize("values, message", [
    ({"count": 2.5}, r"s\.count must be a whole number, got 2\.5"),
    ({"count": True}, r"s\.count must be a whole number"),
    ({"rate": "1e-3"}, r"s\.rate must be a number, got '1e-3' \(a string"),
    ({"rate": math.nan}, r"s\.rate must be a finite number"),
    ({"rate": math.inf}, r"s\.rate must be a finite number"),
    ({"flag": "yes"}, r"s\.flag must be true or false"),
    ({"name": 3}, r"s\.name must be a string"),
    ({"pair": [1]}, r"s\.pair must be a list of 2 values"),
    ({"pair": [1, 0.5]}, r"s\.pair\[1\] must be a whole number"),
    ({"cap": "ten"}, r"s\.cap must be a whole number"),
])
def test_values_of_the_wrong_type_are_refused_naming_the_key(values, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict(Typed, values, "s")


def test_numbers_are_accepted_in_their_natural_forms():
    config = config_from_dict(Typed, {"count": 3.0, "rate": 1, "pair": [4, 5], "cap": None}, "s")
    assert config == Typed(count=3, rate=1.0, pair=(4, 5), cap=None)
    assert isinstance(config.count, int) and isinstance(config.rate, float)


@pytest.mark.parametrize("values, message", [
    ({"lr": math.inf}, r"'finetune'|finetune\.lr must be a finite number"),
    ({"milestones": [-1]}, r"'finetune': milestones must be epochs >= 1, got \[-1\]"),
    ({"milestones": [2.5]}, r"finetune\.milestones\[0\] must be a whole number"),
    ({"epochs": 2.5}, r"finetune\.epochs must be a whole number, got 2\.5"),
    ({"crop": [60, 256]}, r"'finetune': crop must be .* multiple of 16.* got \[60, 256\]"),
])
def test_training_recipes_refuse_values_that_would_misread(values, message):
    with pytest.raises(ConfigError, match=message) as caught:
        config_from_dict(TrainConfig, values, "finetune")
    assert isinstance(caught.value, UserError)  # printed as a message, not a traceback


def test_a_recipe_built_in_python_is_checked_too():
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        TrainConfig(lr=math.nan)
