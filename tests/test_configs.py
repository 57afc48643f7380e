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


def test_phase_configs_name_the_loss_section_of_a_bad_key():
    from pipeline.engine.phase import phase_configs

    model = {"maxdisp": 32, "width": 8, "num_hourglasses": 1}
    _, loss, _ = phase_configs(model, {"variant": "disp"}, {"epochs": 1}, {}, "pretrain.loss")
    assert loss.variant == "disp" and loss.lam == 0.6 and loss.maxdisp == 32  # defaults fill in
    with pytest.raises(ValueError, match=r"'pretrain.loss'.*'lamda'"):
        phase_configs(model, {"lamda": 0.5}, {"epochs": 1}, {}, "pretrain.loss")
