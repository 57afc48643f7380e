from dataclasses import dataclass

import pytest

from pipeline.configs import config_from_dict


@dataclass
class Example:
    lam: float = 0.5
    sizes: tuple = (1, 2)


def test_renames_and_lists_become_tuples():
    config = config_from_dict(Example, {"lambda": 0.6, "sizes": [3, 4]}, "loss", {"lambda": "lam"})
    assert config == Example(lam=0.6, sizes=(3, 4))


def test_unknown_key_names_section_and_key():
    with pytest.raises(ValueError, match=r"'loss'.*'lamda'"):
        config_from_dict(Example, {"lamda": 0.6}, "loss", {"lambda": "lam"})
