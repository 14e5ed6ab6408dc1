"""The one checkpoint format of vlash policies (LeRobot's directory layout) and its loader.

    <output_dir>/checkpoints/<step:06d>/pretrained_model/
        config.json          the policy config, with its "type" (small_vla, flow_mixer, pi0, ...)
        model.safetensors    weights (normalization statistics included for vlash policies)
        vlash.json           `PolicyMeta`: action space, trained offsets, data, training, sim task
        (LeRobot policies: LeRobot's processors; LoRA: adapter/)
    <output_dir>/checkpoints/<step:06d>/training_state/   (written by `vlash.training`)
    <output_dir>/checkpoints/last -> <step:06d>

`load` takes an output dir (follows ``checkpoints/last``), a step dir or a pretrained_model
dir, validates vlash.json and builds the policy its config's "type" names; `save` writes a
pretrained_model dir.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import safetensors.torch
import torch

from vlash.core import rtc as _rtc
from vlash.core.action_space import ActionSpace
from vlash.policies import flow_mixer as _flow_mixer
from vlash.policies import small_vla as _small_vla

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
META_FILE = "vlash.json"
CHECKPOINTS_DIR = "checkpoints"
LAST = "last"
PRETRAINED_DIR = "pretrained_model"
TRAINING_STATE_DIR = "training_state"
NORMALIZER_PREFIX = "normalizer."
"""small_vla: the normalization statistics live in model.safetensors under this prefix."""


# ---- typed metadata ---------------------------------------------------------------------


@dataclass(frozen=True)
class SimTaskMeta:
    """The `vlash.sim.tasks` task a checkpoint was trained on (its scripted expert's demos)."""

    task: str
    action_kind: Literal["delta", "absolute"]
    disturbance: float = 1.0
    """The disturbance level of the demos (1.0: the tasks' own default)."""
    suite: Literal["kinematic", "dynamics"] = "kinematic"
    """The arm model of the task (checkpoints written before the field: kinematic)."""
    action_noise: float = 0.0
    """The env's action noise in the demos (units: see vlash.sim.tasks.base)."""
    experts: int = 1
    """How many scripted-expert variants the demos mix."""
    observation: Literal["symbolic", "image"] = "symbolic"
    """What the policy saw: the symbolic vectors only, or the rendered frames too."""


DatasetKind = Literal["lerobot", "synthetic", "sim_expert", "in_memory"]
"""in_memory: an OffsetDataset handed to `vlash.training.trainer.train` directly."""


@dataclass(frozen=True)
class DatasetMeta:
    kind: DatasetKind
    description: str = ""
    episodes: int = 0
    frames: int = 0


@dataclass(frozen=True)
class TrainingMeta:
    steps: int
    batch_size: int
    lr: float
    seed: int
    final_loss: float
    """Mean loss of the last (up to) 100 steps."""
    wall_s: float


@dataclass(frozen=True)
class RTCTrainMeta:
    """The training-time RTC setting a checkpoint was trained with (`vlash.core.rtc_train`):
    delays d over {0..max_delay} from `distribution`; the first d actions clean, no loss."""

    max_delay: int
    distribution: Literal["uniform", "exponential"] = "uniform"
    decay: float = 1.0
    state_offset_from_prefix: bool = False
    """The state was s_t+d (vlash_rtc_train's sample), not s_t."""


@dataclass(frozen=True)
class PolicyMeta:
    """What a checkpoint is, beyond its weights: written as vlash.json, validated on load."""

    policy_type: str
    horizon: int
    action_space: ActionSpace
    trained_offsets: tuple[int, ...] = (0,)
    dataset: DatasetMeta | None = None
    training: TrainingMeta | None = None
    sim_task: SimTaskMeta | None = None
    rtc_train: RTCTrainMeta | None = None
    """Training-time RTC (None: trained without; such a policy refuses an action prefix)."""
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        if self.format_version != FORMAT_VERSION:
            raise ValueError(
                f"format_version: {self.format_version} is not supported (valid: {FORMAT_VERSION})"
            )
        if not self.policy_type:
            raise ValueError("policy_type: must be a non-empty string")
        if self.horizon < 1:
            raise ValueError(f"horizon: must be >= 1, got {self.horizon}")
        offs = self.trained_offsets
        if not offs or list(offs) != sorted(set(offs)) or offs[0] < 0:
            raise ValueError(
                f"trained_offsets: must be distinct, ascending and >= 0, got {list(offs)}"
            )
        if self.rtc_train is not None and not 0 < self.rtc_train.max_delay < self.horizon:
            raise ValueError(
                f"rtc_train.max_delay: must be in [1, horizon - 1], got {self.rtc_train.max_delay}"
            )

    @property
    def supports_prefix(self) -> bool:
        """Trained with training-time RTC: the policy conditions on a clean action prefix."""
        return self.rtc_train is not None

    @property
    def max_offset(self) -> int:
        return max(self.trained_offsets)

    @property
    def action_kind(self) -> str:
        """ "delta", "absolute" or "discrete" when every dimension is of that kind, else "mixed"."""
        kinds = set(self.action_space.kinds)
        return kinds.pop() if len(kinds) == 1 else "mixed"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Any) -> PolicyMeta:
        """Strict: unknown keys, wrong types and bad values are ValueErrors naming the field."""
        return _decode(cls, data, "")


def _decode(tp: Any, value: Any, where: str) -> Any:
    """`value` (parsed JSON) as type `tp`: dataclasses, Literal, X | None, tuple[T, ...],
    int, float, str, bool."""
    name = where or "vlash.json"
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _decode(inner, value, where)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise ValueError(f"{name}: must be one of {list(typing.get_args(tp))}, got {value!r}")
        return value
    if origin is tuple:
        (item, _ellipsis) = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ValueError(f"{name}: must be a list, got {value!r}")
        return tuple(_decode(item, v, f"{name}[{i}]") for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise ValueError(f"{name}: must be an object, got {value!r}")
        hints = typing.get_type_hints(tp)
        fields = {f.name: f for f in dataclasses.fields(tp)}
        unknown = sorted(set(value) - set(fields))
        if unknown:
            raise ValueError(
                f"{name}: unknown field(s) {unknown}; valid: {sorted(fields)}"
                if where
                else f"vlash.json: unknown field(s) {unknown}; valid: {sorted(fields)}"
            )
        kwargs = {}
        for f in fields.values():
            sub = f"{where}.{f.name}" if where else f.name
            if f.name not in value:
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                    raise ValueError(f"{sub}: missing")
                continue
            kwargs[f.name] = _decode(hints[f.name], value[f.name], sub)
        try:
            return tp(**kwargs)
        except ValueError as e:
            raise ValueError(f"{where}: {e}" if where else str(e)) from None
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{name}: must be a boolean, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name}: must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{name}: must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{name}: must be a string, got {value!r}")
        return value
    raise TypeError(f"{name}: no decoder for {tp!r}")


def write_meta(directory: str | Path, meta: PolicyMeta) -> None:
    Path(directory, META_FILE).write_text(json.dumps(meta.to_dict(), indent=2) + "\n")


def read_meta(path: str | Path) -> PolicyMeta:
    """The validated vlash.json of a checkpoint (any of the paths `load` accepts)."""
    file = resolve(path) / META_FILE
    try:
        data = json.loads(file.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{file}: not valid JSON ({e})") from None
    try:
        return PolicyMeta.from_dict(data)
    except ValueError as e:
        raise ValueError(f"{file}: {e}") from None


# ---- paths ------------------------------------------------------------------------------


def resolve(path: str | Path) -> Path:
    """The pretrained_model dir of `path`: itself, `path`/pretrained_model (a step dir), or
    `path`/checkpoints/last/pretrained_model (an output dir)."""
    p = Path(path)
    for cand in (p, p / PRETRAINED_DIR, p / CHECKPOINTS_DIR / LAST / PRETRAINED_DIR):
        if (cand / META_FILE).is_file() and (cand / CONFIG_FILE).is_file():
            return cand
    raise FileNotFoundError(
        f"{p} is not a vlash checkpoint: no {CONFIG_FILE} + {META_FILE} in it, in "
        f"{PRETRAINED_DIR}/ or in {CHECKPOINTS_DIR}/{LAST}/{PRETRAINED_DIR}/"
    )


def is_checkpoint(path: str | Path) -> bool:
    try:
        resolve(path)
    except FileNotFoundError:
        return False
    return True


# ---- writing ----------------------------------------------------------------------------


def _write_config(directory: Path, policy_type: str, config: Any) -> None:
    body = {"type": policy_type, **dataclasses.asdict(config)}
    (directory / CONFIG_FILE).write_text(json.dumps(body, indent=2) + "\n")


def _check_type(meta: PolicyMeta, policy_type: str) -> None:
    if meta.policy_type != policy_type:
        raise ValueError(f"meta.policy_type is {meta.policy_type!r}, the policy is {policy_type!r}")


def write_flow_mixer(
    directory: str | Path, policy: _flow_mixer.FlowMixerPolicy, meta: PolicyMeta
) -> Path:
    """config.json + model.safetensors (weights and normalization buffers, float32) + vlash.json."""
    _check_type(meta, "flow_mixer")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    _write_config(d, "flow_mixer", policy.cfg)
    state = {k: v.detach().cpu().contiguous().float() for k, v in policy.state_dict().items()}
    safetensors.torch.save_file(state, str(d / WEIGHTS_FILE))
    write_meta(d, meta)
    return d


def write_small_vla(
    directory: str | Path,
    model: _small_vla.SmallVLA,
    normalizer: _small_vla.Normalizer,
    meta: PolicyMeta,
) -> Path:
    """config.json + model.safetensors (model weights and the normalizer's statistics) + vlash.json."""
    _check_type(meta, "small_vla")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    _write_config(d, "small_vla", model.config)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    for group, stats in normalizer.to_stats().items():
        for stat, values in stats.items():
            state[f"{NORMALIZER_PREFIX}{group}.{stat}"] = torch.tensor(values, dtype=torch.float32)
    safetensors.torch.save_file(state, str(d / WEIGHTS_FILE))
    write_meta(d, meta)
    return d


def save(policy: Any, directory: str | Path, meta: PolicyMeta) -> Path:
    """Write `policy` (a FlowMixerPolicy or SmallVLAPolicy) as a pretrained_model dir; the
    files are written beside it and renamed into place."""
    d = Path(directory)
    tmp = d.parent / f".{d.name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    if isinstance(policy, _flow_mixer.FlowMixerPolicy):
        write_flow_mixer(tmp, policy, meta)
    elif isinstance(policy, _small_vla.SmallVLAPolicy):
        write_small_vla(tmp, policy.model, policy.normalizer, meta)
    else:
        raise TypeError(
            f"cannot save a {type(policy).__name__}; valid: FlowMixerPolicy, SmallVLAPolicy "
            "(LeRobot policies are saved by the trainer with LeRobot's own save_pretrained)"
        )
    if d.exists():
        shutil.rmtree(d)
    os.replace(tmp, d)
    return d


# ---- loading ----------------------------------------------------------------------------

Builder = Callable[[Path, dict[str, Any], PolicyMeta, dict[str, Any]], Any]


def _config_of(cls: type, raw: dict[str, Any], overrides: dict[str, Any], path: Path) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - names)
    if unknown:
        raise ValueError(
            f"{path / CONFIG_FILE}: unknown field(s) {unknown}; valid: {sorted(names)}"
        )
    return cls(**{**raw, **overrides})


def _build_flow_mixer(
    d: Path, raw: dict[str, Any], meta: PolicyMeta, overrides: dict[str, Any]
) -> _flow_mixer.FlowMixerPolicy:
    cfg = _config_of(_flow_mixer.FlowMixerConfig, raw, overrides, d)
    if cfg.rtc_method not in ("guided", "bid"):
        raise ValueError(f"unknown rtc_method {cfg.rtc_method!r}; valid: ['guided', 'bid']")
    if cfg.rtc_mask not in _rtc.MASKS or cfg.bid_norm not in _rtc.BID_NORMS:
        raise ValueError(
            f"unknown rtc_mask {cfg.rtc_mask!r} or bid_norm {cfg.bid_norm!r}; valid: "
            f"{list(_rtc.MASKS)}, {list(_rtc.BID_NORMS)}"
        )
    policy = _flow_mixer.FlowMixerPolicy(
        cfg, meta.action_space, _flow_mixer.identity_normalizer(cfg)
    )  # the statistics arrive with the state dict
    policy.load_state_dict(safetensors.torch.load_file(str(d / WEIGHTS_FILE)))
    policy.eval()
    return policy


def load_small_vla(
    d: Path, raw: dict[str, Any], device: torch.device | str = "cpu"
) -> tuple[_small_vla.SmallVLA, _small_vla.Normalizer]:
    """The model and normalizer of a small_vla pretrained_model dir (config.json already read)."""
    model = _small_vla.SmallVLA(_config_of(_small_vla.SmallVLAConfig, raw, {}, d))
    weights = safetensors.torch.load_file(str(d / WEIGHTS_FILE), device=str(device))
    stats: dict[str, dict[str, np.ndarray]] = {}
    for key in [k for k in weights if k.startswith(NORMALIZER_PREFIX)]:
        group, stat = key[len(NORMALIZER_PREFIX) :].rsplit(".", 1)
        stats.setdefault(group, {})[stat] = weights.pop(key).cpu().numpy()
    model.load_state_dict(weights)
    return model.to(device), _small_vla.Normalizer.from_stats(stats)


def _build_small_vla(
    d: Path, raw: dict[str, Any], meta: PolicyMeta, overrides: dict[str, Any]
) -> _small_vla.SmallVLAPolicy:
    device = overrides.get("device", "cpu")
    model, normalizer = load_small_vla(d, raw, device)
    return _small_vla.SmallVLAPolicy(
        model,
        normalizer,
        meta.action_space,
        num_steps=overrides.get("num_steps"),
        device=device,
        seed=overrides.get("seed"),
    )


def _build_lerobot(
    d: Path, raw: dict[str, Any], meta: PolicyMeta, overrides: dict[str, Any]
) -> Any:
    """LeRobot's own loading (policy + processors), pi0.5's state projection when the
    checkpoint has one (type ``vlash_pi05``, or an older export's separate file), and the RTC settings (`lerobot_rtc.ExactRTCConfig`) overridden."""
    from vlash.policies import lerobot_adapters as _la
    from vlash.policies import lerobot_rtc as _lrtc

    lerobot_type = _la.saved_type(d) or meta.policy_type
    if lerobot_type == "vlash_pi05":  # pi0.5 with the state projection in its weights
        from vlash.policies.vlash_pi05 import configuration_vlash_pi05  # noqa: F401 (registers)
    policy, pre, post = _la.load_policy(lerobot_type, str(d))
    projection: Any = None
    if lerobot_type == "vlash_pi05":
        projection = typing.cast(Any, policy).state_projection.eval()
    elif meta.policy_type == "pi05":  # an export from before vlash_pi05: its own file
        projection = _la.load_state_projection(d, policy)
    rtc = _lrtc.ExactRTCConfig(
        **{k[len("rtc_") :]: v for k, v in overrides.items() if k.startswith("rtc_")}
    )
    return _la.LeRobotChunkPolicy(
        policy, pre, post, meta.action_space, state_projection=projection, rtc_config=rtc
    )


_LEROBOT_OVERRIDES = ("rtc_mask", "rtc_beta", "rtc_num_steps")
_FLOW_MIXER_OVERRIDES = (
    "rtc_method",
    "rtc_mask",
    "beta",
    "bid_samples",
    "bid_norm",
    "num_steps",
    "num_threads",
)
REGISTRY: dict[str, tuple[Builder, tuple[str, ...]]] = {
    "flow_mixer": (_build_flow_mixer, _FLOW_MIXER_OVERRIDES),
    "small_vla": (_build_small_vla, ("num_steps", "device", "seed")),
    **{t: (_build_lerobot, _LEROBOT_OVERRIDES) for t in ("pi0", "pi05", "smolvla")},
    **{t: (_build_lerobot, _LEROBOT_OVERRIDES) for t in ("act", "diffusion", "groot")},
    **{t: (_build_lerobot, _LEROBOT_OVERRIDES) for t in ("pi0_fast", "xvla")},
}
"""config "type" -> (builder, the inference settings `load` may override: none changes weights)."""


def load(
    path: str | Path,
    *,
    task: str | None = None,
    action_kind: str | None = None,
    **inference_overrides: Any,
) -> tuple[Any, PolicyMeta]:
    """(policy, meta) from an output dir, a step dir or a pretrained_model dir. `task` /
    `action_kind`: what the caller will run it on; a checkpoint of another vlash.sim task or
    action kind is refused with a clear error."""
    d = resolve(path)
    meta = read_meta(d)
    raw = json.loads((d / CONFIG_FILE).read_text())
    ptype = raw.pop("type", None)
    if ptype == "vlash_pi05" and meta.policy_type == "pi05":
        ptype = "pi05"  # LeRobot's type of a pi0.5 with vlash's state projection
    if ptype != meta.policy_type:
        raise ValueError(
            f"{d}: config.json type {ptype!r} does not match vlash.json policy_type "
            f"{meta.policy_type!r}"
        )
    if ptype not in REGISTRY:
        raise ValueError(f"{d}: unknown policy type {ptype!r}; valid: {sorted(REGISTRY)}")
    if task is not None:
        trained = meta.sim_task.task if meta.sim_task else None
        if trained != task:
            raise ValueError(f"checkpoint {d} was trained on task {trained!r}, not {task!r}")
    if action_kind is not None and meta.action_kind != action_kind:
        raise ValueError(
            f"checkpoint {d} predicts {meta.action_kind!r} actions, the task uses "
            f"{action_kind!r}; valid: a checkpoint trained with action_kind={action_kind!r}"
        )
    builder, allowed = REGISTRY[ptype]
    bad = sorted(set(inference_overrides) - set(allowed))
    if bad:
        raise ValueError(
            f"cannot override {bad} when loading a {ptype} checkpoint; valid: {sorted(allowed)}"
        )
    return builder(d, raw, meta, dict(inference_overrides)), meta


__all__ = [
    "DatasetMeta",
    "PolicyMeta",
    "RTCTrainMeta",
    "SimTaskMeta",
    "TrainingMeta",
    "is_checkpoint",
    "load",
    "read_meta",
    "resolve",
    "save",
]
