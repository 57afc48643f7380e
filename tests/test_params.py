"""params.yaml as the stages read it: every section refuses unknown keys and misread values.

The stage scripts import their shared module `stage_params` from their own folder, which DVC's
`python stages/<stage>.py` puts first on sys.path; tests/stage_scripts.py does the same.
"""

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from stage_scripts import build_stage_configs, load_stage, stage_module

from pipeline.config_dicts import ConfigError

PROJECT = Path(__file__).resolve().parents[1]
params = stage_module("stage_params")
detector_stage, synth_stage, train_stage = (load_stage(name)
                                            for name in ("detector", "synth", "train"))

COMMITTED = params.load_params(PROJECT / "params.yaml")


def test_a_set_may_have_its_own_sparse_ground_truth():
    synth = copy.deepcopy(COMMITTED["synth"])
    synth["finetune"]["sparse"] = True
    configs = synth_stage.synth_configs(synth)
    assert configs["finetune"].sparse and not configs["pretrain"].sparse
    synth["pretrain"]["sparse"] = "yes"
    with pytest.raises(ConfigError, match="synth.pretrain"):
        synth_stage.synth_configs(synth)


def test_the_mask_source_of_each_phase_is_read():
    values = copy.deepcopy(COMMITTED)
    values["pretrain"]["masks"], values["finetune"]["masks"] = "oracle", "shuffled"
    assert train_stage.phase_configs(values, "pretrain")[2].masks == "oracle"
    assert train_stage.phase_configs(values, "finetune")[2].masks == "shuffled"
    values["finetune"]["masks"] = "truth"
    with pytest.raises(ConfigError, match="finetune"):
        train_stage.phase_configs(values, "finetune")


def test_the_committed_params_build_every_stage_config():
    build_stage_configs(COMMITTED)
    model, loss, recipe = train_stage.phase_configs(COMMITTED, "finetune")
    assert loss.lam == COMMITTED["loss"]["lambda"] and loss.maxdisp == model.maxdisp
    assert recipe.device == COMMITTED["runtime"]["device"]


@pytest.mark.parametrize("option", ["split_file", "ids"])
def test_a_split_given_as_a_reader_option_is_refused_naming_the_split_keys(option):
    values = copy.deepcopy(COMMITTED)
    values["data"]["finetune"]["options"] = {option: "data/splits/kitti2015_val.txt"}
    with pytest.raises(ConfigError, match=rf"data\.finetune\.options\.{option}: .*train_split"):
        params.dataset_section(values["data"], "finetune")


@pytest.mark.parametrize("path, key", [
    (("data", "finetune"), "train_splt"),
    (("data", "pretrain"), "optionz"),
    (("synth",), "hieght"),
    (("synth", "pretrain"), "imgs"),
    (("detector",), "stepz"),
    (("masks",), "score_treshold"),
    (("model",), "widht"),
    (("loss",), "lamda"),
    (("pretrain",), "epoch"),
    (("pretrain", "loss"), "lamda"),
    (("finetune",), "milestone"),
    (("eval",), "occlded"),
    (("runtime",), "devise"),
])
def test_every_section_refuses_an_unknown_key_listing_the_known_ones(path, key):
    values = copy.deepcopy(COMMITTED)
    section = values
    for part in path:
        section = section[part]
    section[key] = 1
    with pytest.raises(ConfigError, match=rf"'{'.'.join(path)}': unknown key '{key}' \(known: \["):
        build_stage_configs(values)


@pytest.mark.parametrize("section, key, setter", [
    ("finetune", "device", "runtime.device"),
    ("pretrain", "precision", "runtime.precision"),
    ("loss", "maxdisp", "model.maxdisp"),
])
def test_a_key_another_section_sets_is_refused_not_overwritten(section, key, setter):
    values = copy.deepcopy(COMMITTED)
    values[section][key] = "cpu" if key == "device" else 64
    with pytest.raises(ConfigError, match=rf"'{key}' is set by {setter}"):
        build_stage_configs(values)


@pytest.mark.parametrize("runtime, message", [
    ({"device": "auto", "amp": True}, r"runtime.amp was replaced by runtime.precision: fp16"),
    ({"precision": "fp8"}, r"precision 'fp8' is unknown; use one of"),
    ({"precision": "bf16", "portable": True}, (r"precision 'bf16' with portable: true: the "
                                              r"portable mode computes in fp32")),
    ({"device": "tpu"}, r"device 'tpu' is unknown"),
    ({"nproc_per_node": 0}, r"'runtime': nproc_per_node must be >= 1, got 0"),
    ({"rendezvous": "nohost"}, r"rendezvous must be host:port"),
])
def test_bad_runtime_settings_name_the_fix(runtime, message):
    values = copy.deepcopy(COMMITTED)
    values["runtime"] = runtime if "amp" in runtime else {**values["runtime"], **runtime}
    with pytest.raises(ConfigError, match=message):
        build_stage_configs(values)


@pytest.mark.parametrize("key, value, message", [
    ("maxdisp", 0, r"params section 'model': maxdisp must be a positive multiple of 16"),
    ("maxdisp", 30, r"params section 'model': maxdisp must be a positive multiple of 16"),
    ("width", 0, r"params section 'model': width must be >= 1"),
    ("num_hourglasses", 4, r"params section 'model': num_hourglasses must be 1..3"),
    ("variant", "wide", r"params section 'model': variant must be one of"),
])
def test_a_model_the_network_cannot_build_is_refused_by_the_model_section(key, value, message):
    values = copy.deepcopy(COMMITTED)
    values["model"][key] = value
    with pytest.raises(ConfigError, match=message):
        build_stage_configs(values)


def test_a_missing_gpu_is_one_line_naming_the_key_before_any_work(tmp_path):
    values = copy.deepcopy(COMMITTED)
    values["runtime"]["device"] = "cuda"
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(values))
    result = subprocess.run([sys.executable, str(PROJECT / "stages" / "detector.py")],
                            cwd=tmp_path, capture_output=True, text=True, check=False)
    import torch
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    assert result.returncode == 1
    assert result.stderr.strip() == ("stage detector: error: runtime.device: device 'cuda' was "
                                     "asked for but no GPU is visible: use 'auto' or 'cpu'")
    assert not (tmp_path / "models").exists()


def test_a_batch_the_training_processes_cannot_take_is_refused_by_its_phase():
    values = copy.deepcopy(COMMITTED)
    values["runtime"]["nproc_per_node"] = 4  # the default finetuning batch, 4: one image each
    with pytest.raises(ConfigError, match=r"'finetune': batch_size 4 over 4 processes gives one "
                                          r"image per process, and the 64x256 crop"):
        train_stage.phase_configs(values, "finetune")
    values["runtime"]["nproc_per_node"] = 3
    with pytest.raises(ConfigError, match=r"'pretrain': batch_size 4 does not split over 3"):
        train_stage.phase_configs(values, "pretrain")
    values["runtime"]["nproc_per_node"] = 2
    build_stage_configs(values)  # two images per process train


def test_the_runtime_precision_and_checkpointing_reach_both_training_phases():
    values = copy.deepcopy(COMMITTED)
    values["runtime"]["precision"] = "bf16"  # a machine-specific precision: not portable
    values["runtime"]["portable"] = False
    values["runtime"]["activation_checkpointing"] = True
    for phase in train_stage.PHASES:
        _, _, recipe = train_stage.phase_configs(values, phase)
        assert recipe.precision == "bf16" and recipe.activation_checkpointing


def test_an_unknown_section_and_a_missing_one_are_refused(tmp_path):
    values = copy.deepcopy(COMMITTED)
    values["evaluation"] = {}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(values))
    with pytest.raises(ConfigError, match=r"unknown key 'evaluation'"):
        params.load_params(tmp_path / "params.yaml")
    del values["evaluation"], values["eval"]
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(values))
    with pytest.raises(ConfigError, match=r"lacks the section\(s\) \['eval'\]"):
        params.load_params(tmp_path / "params.yaml")


def test_exponent_numbers_are_numbers_as_dvc_reads_them(tmp_path):
    text = (PROJECT / "params.yaml").read_text().replace("  lr: 0.001", "  lr: 1e-3")
    assert text.count("lr: 1e-3") >= 2  # the pretrain and finetune learning rates
    (tmp_path / "params.yaml").write_text(text)
    values = params.load_params(tmp_path / "params.yaml")
    assert values["finetune"]["lr"] == 0.001
    assert train_stage.phase_configs(values, "finetune")[2].lr == 0.001
    # a quoted number stays a string, and is refused naming its key
    (tmp_path / "params.yaml").write_text(text.replace("lr: 1e-3", "lr: '1e-3'"))
    with pytest.raises(ConfigError, match=r"pretrain\.lr must be a number, got '1e-3'"):
        train_stage.phase_configs(params.load_params(tmp_path / "params.yaml"), "pretrain")


def test_a_stage_prints_a_bad_key_as_one_message_before_any_work(tmp_path):
    values = copy.deepcopy(COMMITTED)
    values["data"]["finetune"]["train_splt"] = "data/splits/kitti2015_train.txt"
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(values))
    result = subprocess.run([sys.executable, str(PROJECT / "stages" / "train.py"), "finetune"],
                            cwd=tmp_path, capture_output=True, text=True, check=False)
    assert result.returncode == 1
    assert "stage finetune: error: params section 'data.finetune': unknown key 'train_splt'" in result.stderr
    assert "Traceback" not in result.stderr and "ImportError" not in result.stderr
    assert not (tmp_path / "models").exists()  # refused before any work


def test_pretraining_from_published_weights_or_none_at_all(tmp_path):
    values = copy.deepcopy(COMMITTED)
    _, _, recipe = train_stage.phase_configs(values, "pretrain")
    assert train_stage.init_weights(values, "pretrain", recipe) is None  # from scratch
    values["pretrain"]["epochs"] = 0
    _, _, recipe = train_stage.phase_configs(values, "pretrain")
    with pytest.raises(ConfigError, match=r"pretrain\.epochs is 0.*pretrain\.init_weights"):
        train_stage.init_weights(values, "pretrain", recipe)
    values["pretrain"]["init_weights"] = str(tmp_path / "psmnet_sceneflow.tar")
    with pytest.raises(ConfigError, match=r"psmnet_sceneflow\.tar not found"):
        train_stage.init_weights(values, "pretrain", recipe)
    (tmp_path / "psmnet_sceneflow.tar").write_bytes(b"weights")
    assert train_stage.init_weights(values, "pretrain", recipe) == tmp_path / "psmnet_sceneflow.tar"
    assert train_stage.init_weights(values, "finetune", recipe) == train_stage.PRETRAINED
