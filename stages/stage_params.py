"""params.yaml for the stages: one loader, the sections' records, the datasets' readers.

Every stage starts with `load_params()` and builds what it reads into a checked record before
any work: the library's configs (pipeline.*Config) where there is one, built by the stage,
and the small records below where only stages read a section. An unknown section or key
(`train_splt:`) is an error listing the known keys, and a value of the wrong type (a quoted
number, a fractional epoch count, NaN) names its key. A stage depends on (dvc.yaml `params:`)
every section it builds, whole, so a typo added to one reruns the stage, which refuses it.

YAML note: PyYAML reads `1e-3` as a string (YAML 1.1 wants `1.0e-3`); DVC reads it as a
number (YAML 1.2). The loader here follows YAML 1.2, so both agree.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml
from portable_start import PARAMS_FILE

from pipeline.config_dicts import ConfigError, config_from_dict, reject_unknown_keys
from pipeline.datasets import make_reader
from pipeline.host_memory import keep_freed_memory
from pipeline.portable import portable_in_force, restart_with_pins
from pipeline.runtime import DeviceError, check_runtime_settings, resolve_device

# where the synth stages render the embedded benchmark's sets (synth@pretrain, synth@finetune);
# the pretraining set's instance annotations are what the detector trains on
SYNTHETIC_SETS = {"pretrain": Path("data/synth/pretrain"), "finetune": Path("data/synth/kitti")}
SECTIONS = ("data", "synth", "detector", "masks", "model", "loss", "pretrain", "finetune",
            "eval", "runtime")
# Config fields that another section sets, so a phase or loss section may not: they would be
# overwritten without a word.
SET_ELSEWHERE = {"device": "runtime.device", "precision": "runtime.precision",
                 "activation_checkpointing": "runtime.activation_checkpointing",
                 "maxdisp": "model.maxdisp"}


class Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading floats as YAML 1.2 does (`1e-3`, `5E+2` are numbers)."""


Yaml12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def load_params(path=PARAMS_FILE) -> dict:
    """params.yaml as a dict; ConfigError for a missing file, bad YAML or an unknown section."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path} not found: run the stages from the project root")
    try:
        params = yaml.load(path.read_text(), Loader=Yaml12Loader)
    except yaml.YAMLError as error:
        raise ConfigError(f"{path} is not valid YAML: {error}") from None
    reject_unknown_keys(params, SECTIONS, f"{path} (top level)")
    missing = [section for section in SECTIONS if section not in params]
    if missing:
        raise ConfigError(f"{path} lacks the section(s) {missing}")
    return params


def reject_set_elsewhere(section: dict, name: str) -> None:
    """ConfigError for a key of `section` that another section sets (SET_ELSEWHERE)."""
    for key in section or {}:
        if key in SET_ELSEWHERE:
            raise ConfigError(f"params section '{name}': '{key}' is set by {SET_ELSEWHERE[key]}, "
                              f"not here; remove it")


# --- sections that only stages read ------------------------------------------------------

@dataclass(frozen=True)
class DatasetSection:
    """One entry of `data`: a dataset a training phase reads (and the masks stage covers)."""

    kind: str
    root: str
    train_split: str | None = None  # null: every image of the root
    val_split: str | None = None
    options: dict = field(default_factory=dict)  # reader options (pipeline.datasets readers)


# These records have no defaults: params.yaml gives every key (its comments say what they do).

@dataclass(frozen=True)
class MaskSettings:
    """`masks`: which detections count as vehicles, and the batch of the masks stage."""

    classes: tuple[str, ...]
    score_threshold: float
    mask_threshold: float
    batch_size: int


@dataclass(frozen=True)
class EvalSettings:
    """`eval`: how the evaluate stage scores the validation split."""

    depth_edges: tuple[float, ...]
    occluded: bool
    visualisations: int


@dataclass(frozen=True)
class RuntimeSettings:
    """`runtime`: where stages run (joins each training phase's TrainConfig), and how many
    training processes (the training stages launch torchrun themselves for more than one)."""

    device: str
    precision: str
    portable: bool
    activation_checkpointing: bool
    keep_freed_memory: bool
    nproc_per_node: int
    nnodes: int
    rendezvous: str

    def __post_init__(self):
        check_runtime_settings(self.device, self.precision)
        if self.portable and self.precision not in ("auto", "fp32"):
            raise ValueError(f"precision '{self.precision}' with portable: true: the portable "
                             "mode computes in fp32 (bits that repeat on every CPU kind); set "
                             "portable: false for a machine-specific precision")
        for name in ("nproc_per_node", "nnodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        host, _, port = self.rendezvous.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"rendezvous must be host:port (torchrun's --rdzv_endpoint, a "
                             f"machine every node reaches), got {self.rendezvous!r}")

    @property
    def processes(self) -> int:
        """Training processes in all: per node times nodes."""
        return self.nproc_per_node * self.nnodes


# --- what the stages build from the sections -------------------------------------------------

# Reader options that pick images; a phase's split keys set them.
SPLIT_OPTIONS = ("split_file", "ids")


def dataset_section(data: dict, name: str) -> DatasetSection:
    if not isinstance(data, dict) or name not in data:
        raise ConfigError(f"params section 'data' has no dataset '{name}'")
    section = config_from_dict(DatasetSection, data[name], f"data.{name}")
    if not isinstance(section.options, dict):
        raise ConfigError(f"data.{name}.options must be a mapping (e.g. {{}}), got {section.options!r}")
    for key in SPLIT_OPTIONS:
        if key in section.options:
            raise ConfigError(f"data.{name}.options.{key}: the stages choose the images through "
                              f"data.{name}.train_split / val_split; set the split there")
    return section


def dataset_reader(data: dict, name: str, split_key: str | None = None, **options):
    """The reader of `data.<name>`: `split_key` names the split to read ("train_split",
    "val_split"; None or a null value: every image); `options` join the section's own."""
    section = dataset_section(data, name)
    split_file = getattr(section, split_key) if split_key else None
    return make_reader(section.kind, section.root, split_file=split_file,
                       **section.options, **options)


def mask_settings(params: dict) -> MaskSettings:
    return config_from_dict(MaskSettings, params["masks"], "masks")


def eval_settings(params: dict) -> EvalSettings:
    return config_from_dict(EvalSettings, params["eval"], "eval")


def runtime_settings(params: dict) -> RuntimeSettings:
    """`runtime` as RuntimeSettings; with `portable` on, precision auto means fp32."""
    section = params["runtime"]
    if isinstance(section, dict) and "amp" in section:
        raise ConfigError("runtime.amp was replaced by runtime.precision: fp16 for amp: true "
                          "on a GPU, fp32 for amp: false (or bf16; see params.yaml)")
    runtime = config_from_dict(RuntimeSettings, section, "runtime")
    if runtime.portable:
        runtime = replace(runtime, precision="fp32")
    return runtime


def pin_kernels(params: dict) -> None:
    """With `runtime.portable` on and its pins not yet in this process's environment, start the
    stage again with them (pipeline.portable); the libraries read them only when they load."""
    if runtime_settings(params).portable and not portable_in_force():
        restart_with_pins("runtime.portable")


def apply_runtime_settings(params: dict) -> RuntimeSettings:
    """`runtime`, with its process-wide settings applied: with `portable` the kernel libraries
    pinned (pipeline.portable: the stage starts again with them where they are not yet in its
    environment); with `keep_freed_memory` glibc keeps freed memory in the process
    (pipeline.host_memory). A stage calls this once, before its work."""
    runtime = runtime_settings(params)
    pin_kernels(params)
    try:  # a device this machine lacks is said before any work, naming the key
        resolve_device(runtime.device)
    except DeviceError as error:
        raise ConfigError(f"runtime.device: {error}") from None
    if runtime.keep_freed_memory and not keep_freed_memory():
        print("runtime.keep_freed_memory: this C library has no glibc mallopt; memory is "
              "handled as by default")
    return runtime
