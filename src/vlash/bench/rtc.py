"""`vlash bench rtc [--json FILE]`: exact RTC vs Sync vs LeRobot's RTC on LeRobot flow policies.

On the same tiny random pi0, pi0.5 and SmolVLA (CPU by default), per model and per call:

    sync        LeRobot's `predict_action_chunk` (plain Euler sampling)
    exact_soft  vlash's RTC: the real VJP through the denoiser, PI's soft prefix mask
    exact_hard  the same with the hard mask (1 on the frozen prefix, 0 after)
    lerobot     LeRobot 0.6.1's own RTC (`RTCConfig`, EXP schedule): its velocity is computed
                before grad is enabled, so its "Jacobian" is the identity

Reported: p50/p99 latency, each method's ratio to sync (the paper: RTC / Sync 2.09x on
pi0.5, H100), and how far each chunk's frozen prefix is from the previous chunk
(mean |a_i - prev_i| over i < d, in the model's normalized space). All methods share the
observation, the previous chunk and the initial noise.
"""

from __future__ import annotations

import copy
import json
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal
from unittest import mock

import torch

from vlash.bench import gpu as _gpu
from vlash.cli_args import parse
from vlash.core import rtc as _rtc
from vlash.policies import lerobot_rtc as _lrtc

ModelKind = Literal["pi0", "pi05", "smolvla"]
METHODS = ("sync", "exact_soft", "exact_hard", "lerobot")


@dataclass(frozen=True)
class RTCBenchConfig:
    models: tuple[ModelKind, ...] = ("pi0", "pi05", "smolvla")
    device: str = "cpu"
    delay: int = 5  # d: the frozen prefix
    execution_horizon: int = 25  # s
    beta: float = 5.0
    warmup: int = 1
    calls: int = 5
    seed: int = 0


def build_pi0(device: str) -> Any:
    """A tiny random PI0Policy (the construction of `vlash.bench.gpu.build_pi05`, for pi0)."""
    from lerobot.policies.pi0 import modeling_pi0
    from lerobot.policies.pi0.configuration_pi0 import PI0Config
    from transformers.models.auto import CONFIG_MAPPING

    cfg = PI0Config(
        dtype="float32",
        device=device,
        image_resolution=(32, 32),
        tokenizer_max_length=16,
        **_gpu._features_for((3, 32, 32)),
    )
    gemma = modeling_pi0.GemmaConfig(
        width=64, depth=1, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=8
    )
    mapping = {"paligemma": _gpu._tiny_paligemma, "gemma": CONFIG_MAPPING["gemma"]}
    with (
        mock.patch.object(modeling_pi0, "get_gemma_config", lambda _v: gemma),
        mock.patch.object(modeling_pi0, "CONFIG_MAPPING", mapping),
        torch.device(device),
    ):
        policy = modeling_pi0.PI0Policy(cfg)
    proj = policy.model.paligemma_with_expert.paligemma.model.multi_modal_projector
    proj.linear = torch.nn.Linear(32, 64, device=device)
    return policy.eval()


def build(kind: ModelKind, device: str, tmp: Path) -> Any:
    torch.manual_seed(0)
    if kind == "pi0":
        return build_pi0(device)
    if kind == "pi05":
        return _gpu.build_pi05(True, device, "float32")
    _gpu.write_smolvlm(tmp, True)
    return _gpu.build_smolvla(True, device, tmp)


def lerobot_rtc_policy(policy: Any, cfg: RTCBenchConfig) -> Any:
    """A copy of `policy` with LeRobot's own RTC enabled (its public config + processor)."""
    from lerobot.configs.types import RTCAttentionSchedule
    from lerobot.policies.rtc.configuration_rtc import RTCConfig

    other = copy.deepcopy(policy)
    other.config.rtc_config = RTCConfig(
        enabled=True,
        prefix_attention_schedule=RTCAttentionSchedule.EXP,
        max_guidance_weight=cfg.beta,
        execution_horizon=cfg.execution_horizon,
    )
    other.init_rtc_processor()
    return other


def bench_model(kind: ModelKind, cfg: RTCBenchConfig, tmp: Path) -> dict[str, Any]:
    policy = build(kind, cfg.device, tmp)
    g = torch.Generator().manual_seed(cfg.seed)
    state = torch.rand(1, _gpu.STATE_DIM, generator=g) * 2 - 1
    obs = _gpu.observation(policy, "smolvla" if kind == "smolvla" else "pi05", state, cfg.seed)
    h, amax = int(policy.config.chunk_size), int(policy.config.max_action_dim)
    a = _lrtc.action_dim(policy)
    noise = torch.randn(1, h, amax, generator=g).to(cfg.device)
    prev = torch.randn(1, h, a, generator=g).to(cfg.device)
    d, s = cfg.delay, cfg.execution_horizon
    w = {m: torch.as_tensor(_rtc.mask_weights(m, h, d, s)).float() for m in ("soft", "hard")}
    theirs = lerobot_rtc_policy(policy, cfg)

    def sync() -> torch.Tensor:
        with torch.no_grad():
            return policy.predict_action_chunk(dict(obs), noise=noise.clone())

    def exact(mask: Literal["soft", "hard"]) -> torch.Tensor:
        return _lrtc.guided_chunk(
            policy, dict(obs), prev, w[mask], beta=cfg.beta, noise=noise.clone()
        )

    def lerobot() -> torch.Tensor:
        with torch.no_grad():
            return theirs.predict_action_chunk(
                dict(obs),
                noise=noise.clone(),
                inference_delay=d,
                prev_chunk_left_over=prev,
                execution_horizon=s,
            )

    fns = {
        "sync": sync,
        "exact_soft": lambda: exact("soft"),
        "exact_hard": lambda: exact("hard"),
        "lerobot": lerobot,
    }
    timing = _gpu.time_interleaved(fns, cfg.warmup, cfg.calls, cfg.device)
    prefix_err = {}
    for name, fn in fns.items():
        chunk = fn()[..., :a]
        prefix_err[name] = float((chunk[:, :d] - prev[:, :d]).abs().mean())
    p50 = {k: v["p50_ms"] for k, v in timing.items()}
    return {
        "chunk_size": h,
        "max_action_dim": amax,
        "num_steps": _lrtc.num_steps_of(policy),
        "params": sum(p.numel() for p in policy.parameters()),
        "latency": timing,
        "over_sync_p50": {k: p50[k] / p50["sync"] for k in METHODS},
        "exact_over_lerobot_p50": p50["exact_soft"] / p50["lerobot"],
        "prefix_abs_err": prefix_err,
    }


def run(cfg: RTCBenchConfig) -> dict[str, Any]:
    t0 = time.perf_counter()
    out: dict[str, Any] = {"config": asdict(cfg), "environment": {"torch": torch.__version__,
                           "threads": torch.get_num_threads(), "device": cfg.device}}  # fmt: skip
    out["models"] = {}
    for kind in cfg.models:
        with tempfile.TemporaryDirectory() as tmp:
            out["models"][kind] = bench_model(kind, cfg, Path(tmp))
    out["wall_s"] = time.perf_counter() - t0
    return out


def table(result: dict[str, Any]) -> str:
    c = result["config"]
    lines = [
        f"RTC bench on {c['device']} (d={c['delay']}, s={c['execution_horizon']}, "
        f"beta={c['beta']}; tiny random models; paper: RTC/Sync 2.09x on pi0.5, H100)",
        f"{'model':8} {'method':11} {'p50 ms':>8} {'p99 ms':>8} {'/sync':>6} {'prefix err':>10}",
    ]
    for kind, m in result["models"].items():
        for name in METHODS:
            lat = m["latency"][name]
            lines.append(
                f"{kind:8} {name:11} {lat['p50_ms']:8.1f} {lat['p99_ms']:8.1f} "
                f"{m['over_sync_p50'][name]:6.2f} {m['prefix_abs_err'][name]:10.3f}"
            )
        lines.append(f"{kind:8} exact/lerobot p50: {m['exact_over_lerobot_p50']:.2f}x")
    lines.append(f"wall: {result['wall_s']:.0f} s")
    return "\n".join(lines)


@dataclass(frozen=True)
class RTCBenchCLIConfig:
    """`vlash bench rtc`: exact RTC vs Sync vs LeRobot's RTC on LeRobot flow policies."""

    json: str | None = None  # write the figures to this file
    models: tuple[ModelKind, ...] | None = None  # comma list of pi0,pi05,smolvla (default: all)
    device: str | None = None  # torch device (default cpu)
    calls: int | None = None  # timed calls per model and method (default 5)
    delay: int | None = None  # d: the frozen prefix (default 5)
    execution_horizon: int | None = None  # s: actions executed per chunk (default 25)


def parse_args(argv: list[str] | None) -> tuple[RTCBenchConfig, str | None]:
    a = parse(RTCBenchCLIConfig, argv, prog="vlash bench rtc")
    over: dict[str, Any] = {}
    if a.models:
        over["models"] = a.models
    for key, value in (("device", a.device), ("calls", a.calls), ("delay", a.delay),
                       ("execution_horizon", a.execution_horizon)):  # fmt: skip
        if value is not None:
            over[key] = value
    return RTCBenchConfig(**over), a.json


def main(argv: list[str] | None = None) -> int:
    cfg, path = parse_args(argv)
    result = run(cfg)
    print(table(result))
    if path:
        Path(path).write_text(json.dumps(result, indent=2) + "\n")
    return 0
