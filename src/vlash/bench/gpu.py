"""`vlash bench gpu`: inference latency (Sync / VLASH / exact RTC) and fine-tuning step time
of full-size LeRobot pi0.5 and SmolVLA with random weights on one GPU.

Inference (one 224 px image for pi0.5, 512 px for SmolVLA, bf16, batch 1): Sync and VLASH are
the same `predict_action_chunk` call, VLASH only puts the rolled-forward state in the
observation (pi0.5: in the tokenized prompt; SmolVLA: in `observation.state`); the two are
timed interleaved, so their ratio isolates what VLASH adds (nothing). Exact RTC is guided
sampling with a real VJP through LeRobot's `denoise_step` (`vlash.policies.lerobot_rtc`).
With K = 25 actions executed per chunk at 50 Hz (D = K / fps = 500 ms) and latency L, the max
reaction time is D + 2L for synchronous inference and 2L for VLASH, a speed-up (D+2L)/(2L).

Fine-tuning: one optimizer step through vlash's LeRobot trainable module at the same effective
batch B * (Delta_max + 1) targets: standard (B * (Delta_max + 1) single-offset samples) vs
shared observation (B samples, Delta_max + 1 packed branches); full fine-tuning and LoRA.

`--tiny` runs everything on tiny locally-built models on CPU (a smoke test of the script).
No weights or configs are downloaded: SmolVLA's SmolVLM2 backbone config is rebuilt locally
from the published SmolVLM2-500M shapes (labelled as such in the JSON).
"""

from __future__ import annotations

import contextlib
import importlib
import math
import platform
import statistics
import subprocess
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal
from unittest import mock

import torch
from torch import Tensor, nn
from tqdm import tqdm

from vlash.cli_args import parse
from vlash.core import features as _features
from vlash.core import rtc as _rtc
from vlash.data import offsets as _offsets
from vlash.policies import lerobot_rtc as _lrtc
from vlash.report import write_json

ModelName = Literal["pi05", "smolvla"]
IMAGE_KEY = "observation.images.base_0_rgb"
STATE_DIM = 14  # a bimanual arm's state/action; padded to the policies' max_state_dim (32)
SMOLVLM2_500M = "SmolVLM2-500M-Video-Instruct shapes, rebuilt locally (no hub download)"


@dataclass(frozen=True)
class BenchConfig:
    tiny: bool = False
    device: str = "cuda"
    models: tuple[ModelName, ...] = ("pi05", "smolvla")
    fps: float = 50.0
    execution_horizon: int = 25  # K: actions executed per chunk
    rtc_delay: int = 5  # d: frozen prefix of the RTC weights (actions executed during inference)
    rtc_beta: float = 5.0
    warmup: int = 5
    calls: int = 100
    compile: bool = True
    compile_mode: str = "default"  # LeRobot's default "max-autotune" takes minutes per graph
    compile_backend: str = "inductor"
    train_batch: int = 2  # B: samples per step in shared mode
    max_offsets: tuple[int, ...] = (1, 2, 3, 4)
    train_warmup: int = 2
    train_steps: int = 5
    lora: bool = True
    full_finetune: bool = True
    budget_s: float = 420.0  # parts that would start after this are skipped (8 min total)
    seed: int = 0


def tiny_config() -> BenchConfig:
    return BenchConfig(
        tiny=True,
        device="cpu",
        warmup=1,
        calls=5,
        compile=True,
        compile_backend="eager",  # exercises dynamo tracing without a C++ toolchain
        train_batch=2,
        max_offsets=(1, 2),
        train_warmup=1,
        train_steps=2,
        budget_s=110.0,
    )


# ---------------------------------------------------------------- model builders


def _tiny_paligemma() -> Any:
    from transformers.models.auto import CONFIG_MAPPING

    c = CONFIG_MAPPING["paligemma"]()
    c.vision_config.hidden_size = 32
    c.vision_config.num_hidden_layers = 1
    c.vision_config.num_attention_heads = 2
    c.vision_config.patch_size = 8
    return c


def _features_for(image_shape: tuple[int, int, int]) -> dict[str, Any]:
    from lerobot.configs.types import FeatureType, PolicyFeature

    return {
        "input_features": {
            _features.STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
            IMAGE_KEY: PolicyFeature(FeatureType.VISUAL, image_shape),
        },
        "output_features": {_features.ACTION: PolicyFeature(FeatureType.ACTION, (STATE_DIM,))},
    }


def build_pi05(tiny: bool, device: str, dtype: str, **overrides: Any) -> Any:
    """PI05Policy from `PI05Config` defaults (random weights, built on `device`); `tiny`
    shrinks gemma/SigLIP by swapping LeRobot's config lookups during construction only, as
    the offline test builders do."""
    from lerobot.policies.pi05 import modeling_pi05
    from lerobot.policies.pi05.configuration_pi05 import PI05Config

    res = 32 if tiny else 224
    kw: dict[str, Any] = dict(dtype=dtype, device=device, **_features_for((3, res, res)))
    if tiny:
        kw.update(image_resolution=(32, 32), tokenizer_max_length=16)
    cfg = PI05Config(**{**kw, **overrides})
    ctx: contextlib.AbstractContextManager[Any] = contextlib.nullcontext()
    if tiny:
        from transformers.models.auto import CONFIG_MAPPING

        gemma = modeling_pi05.GemmaConfig(
            width=64, depth=1, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=8
        )
        mapping = {"paligemma": _tiny_paligemma, "gemma": CONFIG_MAPPING["gemma"]}
        ctx = contextlib.ExitStack()
        ctx.enter_context(mock.patch.object(modeling_pi05, "get_gemma_config", lambda _v: gemma))
        ctx.enter_context(mock.patch.object(modeling_pi05, "CONFIG_MAPPING", mapping))
    with ctx, torch.device(device):
        policy = modeling_pi05.PI05Policy(cfg)
    if tiny:
        proj = policy.model.paligemma_with_expert.paligemma.model.multi_modal_projector
        proj.linear = nn.Linear(32, 64, device=device)
    return policy.eval()


def write_smolvlm(directory: Path, tiny: bool) -> str:
    """A SmolVLM config + processor (character tokenizer) in `directory`; full size uses the
    published SmolVLM2-500M shapes. Returns the label recorded in the JSON."""
    from vlash.policies import local_smolvlm

    shape = local_smolvlm.TINY if tiny else local_smolvlm.SMOLVLM2_500M
    local_smolvlm.write_smolvlm(directory, shape)
    if not tiny:
        return SMOLVLM2_500M
    return f"tiny local SmolVLM ({shape.num_hidden_layers} layers, width {shape.hidden_size})"


def build_smolvla(tiny: bool, device: str, vlm_dir: Path, **overrides: Any) -> Any:
    """SmolVLAPolicy from `SmolVLAConfig` defaults with the local SmolVLM config in `vlm_dir`
    (random weights; LeRobot's SmolVLA has no dtype switch: its VLM is built in float32)."""
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    res = 32 if tiny else 512
    kw: dict[str, Any] = dict(
        vlm_model_name=str(vlm_dir), load_vlm_weights=False, device=device,
        **_features_for((3, res, res)),
    )  # fmt: skip
    if tiny:
        kw.update(resize_imgs_with_padding=(32, 32), num_vlm_layers=4, tokenizer_max_length=16)
    with torch.device(device):
        policy = SmolVLAPolicy(SmolVLAConfig(**{**kw, **overrides}))
    return policy.eval()


# ---------------------------------------------------------------- observations


def state_tokens(state: Tensor, prompt_len: int, vocab: int, g: torch.Generator) -> Tensor:
    """pi0.5-style prompt ids: random 'task' ids, then the state discretized into 256 bins
    (one id per dimension), padded to `prompt_len`. A stand-in for the PaliGemma tokenizer,
    which needs a download; the sequence length and mask are what the latency depends on."""
    b = state.shape[0]
    task = torch.randint(1000, min(vocab, 20000), (b, prompt_len), generator=g)
    bins = ((state.clamp(-1, 1) + 1) * 127.5).long()  # [B, S]
    n = min(bins.shape[1], prompt_len // 2)
    task[:, prompt_len // 4 : prompt_len // 4 + n] = 300 + bins[:, :n]
    return task


def observation(policy: Any, kind: ModelName, state: Tensor, seed: int) -> dict[str, Any]:
    """One preprocessed observation batch (normalized state, image in [0, 1], token ids)."""
    g = torch.Generator().manual_seed(seed)
    cfg = policy.config
    device = next(policy.parameters()).device
    res = cfg.image_resolution if kind == "pi05" else cfg.resize_imgs_with_padding
    b = state.shape[0]
    img = torch.rand(b, 3, *res, generator=g)
    plen = int(cfg.tokenizer_max_length)
    vocab = 257152 if kind == "pi05" else 49280
    if cfg.tokenizer_max_length <= 16:
        vocab = 100  # tiny models have tiny vocabularies
        tokens = torch.randint(10, vocab, (b, plen), generator=g)
        if kind == "pi05":
            bins = ((state.clamp(-1, 1) + 1) * 40).long()
            tokens[:, 2 : 2 + min(STATE_DIM, plen - 4)] = 10 + bins[:, : min(STATE_DIM, plen - 4)]
    elif kind == "pi05":
        tokens = state_tokens(state, plen, vocab, g)
    else:
        tokens = torch.randint(1000, vocab, (b, plen), generator=g)
    mask = torch.ones(b, plen, dtype=torch.bool)
    return {
        IMAGE_KEY: img.to(device),
        _features.STATE: state.to(device),
        _lrtc.OBS_LANGUAGE_TOKENS: tokens.to(device),
        _lrtc.OBS_LANGUAGE_ATTENTION_MASK: mask.to(device),
    }


# ---------------------------------------------------------------- timing


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _percentiles(ms: list[float]) -> dict[str, float]:
    s = sorted(ms)

    def q(p: float) -> float:
        return s[min(len(s) - 1, max(0, math.ceil(p * len(s)) - 1))]

    return {"p50_ms": q(0.5), "p99_ms": q(0.99), "mean_ms": statistics.fmean(s), "n": len(s)}


def time_interleaved(
    fns: dict[str, Callable[[], Any]], warmup: int, calls: int, device: str
) -> dict[str, dict[str, float]]:
    """Per-call latency of each fn, called round-robin (so drift hits all alike)."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    _sync(device)
    ms: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(calls):
        for k, fn in fns.items():
            _sync(device)
            t0 = time.perf_counter()
            fn()
            _sync(device)
            ms[k].append((time.perf_counter() - t0) * 1e3)
    return {k: _percentiles(v) for k, v in ms.items()}


def reaction(latency_ms: float, cfg: BenchConfig) -> dict[str, float]:
    """Max reaction time: synchronous D + 2L, VLASH 2L (D = K / fps)."""
    d = cfg.execution_horizon / cfg.fps * 1e3
    two_l = 2 * latency_ms
    return {"D_ms": d, "sync_D_plus_2L_ms": d + two_l, "vlash_2L_ms": two_l,
            "speedup": (d + two_l) / two_l}  # fmt: skip


# ---------------------------------------------------------------- inference


def _error(e: BaseException) -> dict[str, str]:
    return {"error": f"{type(e).__name__}: {e}".splitlines()[0][:400]}


def _rtc_call(
    policy: Any, obs: dict[str, Any], cfg: BenchConfig, step: Callable[..., Tensor] | None
) -> Callable[[], Tensor]:
    h = int(policy.config.chunk_size)
    w = torch.as_tensor(_rtc.prefix_weights(h, cfg.rtc_delay, cfg.execution_horizon)).float()
    prev = torch.randn(1, h, _lrtc.action_dim(policy), generator=torch.Generator().manual_seed(1))

    def call() -> Tensor:
        return _lrtc.guided_chunk(policy, obs, prev, w, beta=cfg.rtc_beta, denoise_step=step)

    return call


def bench_inference(policy: Any, kind: ModelName, cfg: BenchConfig) -> dict[str, Any]:
    """Sync / VLASH / exact RTC latency, eager and compiled."""
    g = torch.Generator().manual_seed(cfg.seed)
    s_t = torch.rand(1, STATE_DIM, generator=g) * 2 - 1
    s_future = (s_t + 0.05 * torch.randn(1, STATE_DIM, generator=g)).clamp(-1, 1)
    sync_obs = observation(policy, kind, s_t, cfg.seed)
    vlash_obs = observation(policy, kind, s_future, cfg.seed)  # same image / task, new state
    out: dict[str, Any] = {}
    with torch.no_grad():
        chunk = policy.predict_action_chunk(dict(sync_obs))
    out["chunk_shape"] = list(chunk.shape)

    def plain(obs: dict[str, Any]) -> Callable[[], Tensor]:
        return lambda: policy.predict_action_chunk(dict(obs))

    variants: list[tuple[str, Callable[[], dict[str, Any]]]] = [("eager", lambda: {})]
    if cfg.compile:
        variants.append(("compiled", lambda: _compile(policy, cfg)))
    for name, setup in variants:
        res: dict[str, Any] = {}
        try:
            extra = setup()
            t0 = time.perf_counter()
            fns = {"sync": plain(sync_obs), "vlash": plain(vlash_obs)}
            lat = time_interleaved(fns, cfg.warmup, cfg.calls, cfg.device)
            res.update(lat, warmup_s=time.perf_counter() - t0)
            res["vlash_over_sync_p50"] = lat["vlash"]["p50_ms"] / lat["sync"]["p50_ms"]
            res["reaction_p50"] = reaction(lat["vlash"]["p50_ms"], cfg)
            res["reaction_p99"] = reaction(lat["vlash"]["p99_ms"], cfg)
            try:
                rtc = time_interleaved(
                    {"rtc": _rtc_call(policy, sync_obs, cfg, extra.get("denoise_step"))},
                    cfg.warmup, cfg.calls, cfg.device,
                )["rtc"]  # fmt: skip
                res["rtc"] = rtc
                res["rtc_over_sync_p50"] = rtc["p50_ms"] / lat["sync"]["p50_ms"]
                res["rtc_reaction_p50"] = reaction(rtc["p50_ms"], cfg)
            except Exception as e:  # noqa: BLE001 - recorded in the JSON, the bench goes on
                res["rtc"] = _error(e)
            if extra:
                res["compile"] = {"mode": cfg.compile_mode, "backend": cfg.compile_backend}
        except Exception as e:  # noqa: BLE001
            res.update(_error(e))
        finally:
            _uncompile(policy)
        out[name] = res
    return out


def _compile(policy: Any, cfg: BenchConfig) -> dict[str, Any]:
    """What LeRobot's `compile_model` flag does at construction (torch.compile of the model's
    `sample_actions`), applied to this instance; plus a compiled `denoise_step` for RTC."""
    model = policy.model
    kw: dict[str, Any] = {"backend": cfg.compile_backend}
    if cfg.compile_backend == "inductor":
        kw["mode"] = cfg.compile_mode
    torch._dynamo.reset()
    model.sample_actions = torch.compile(model.sample_actions, **kw)
    return {"denoise_step": torch.compile(model.denoise_step, **kw)}


def _uncompile(policy: Any) -> None:
    policy.model.__dict__.pop("sample_actions", None)


# ---------------------------------------------------------------- fine-tuning


def trainable_module() -> type:
    """vlash's LeRobot trainable module, wherever it lives (it is moving to vlash.training)."""
    for mod in ("vlash.training.lerobot", "vlash.policies.lerobot_adapters"):
        with contextlib.suppress(ImportError, AttributeError):
            return importlib.import_module(mod).LeRobotTrainable
    raise ImportError("LeRobotTrainable not found in vlash.training.lerobot or lerobot_adapters")


def train_batch(policy: Any, kind: ModelName, b: int, n: int | None, seed: int) -> dict:
    """Preprocessed training batch: n branches ([B, n, ...] state/actions), or single-offset
    samples when n is None."""
    g = torch.Generator().manual_seed(seed)
    h = int(policy.config.chunk_size)
    lead = (b,) if n is None else (b, n)
    obs = observation(policy, kind, torch.rand(b, STATE_DIM, generator=g) * 2 - 1, seed)
    device = obs[IMAGE_KEY].device
    obs[_features.STATE] = (torch.rand(*lead, STATE_DIM, generator=g) * 2 - 1).to(device)
    obs[_features.ACTION] = torch.randn(*lead, h, STATE_DIM, generator=g).to(device)
    if n is not None:
        obs[_offsets.IS_PAD] = torch.zeros(b, n, h, dtype=torch.bool, device=device)
        obs[_offsets.BRANCH_VALID] = torch.ones(b, n, dtype=torch.bool, device=device)
    return obs


def _lora_wrap(policy: Any) -> Any:
    from vlash.training import lora as _lora
    from vlash.training.config import LoRAConfig

    targets = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
    return _lora.apply_lora(
        policy, LoRAConfig(enabled=True, r=16, alpha=32, target_modules=targets, modules_to_save=())
    )


def bench_train_step(
    module: Any, batch: dict, cfg: BenchConfig, opt: torch.optim.Optimizer
) -> dict[str, float]:
    params = [p for p in module.parameters() if p.requires_grad]

    def step(i: int) -> None:
        opt.zero_grad(set_to_none=True)
        amp = (
            torch.autocast("cuda", dtype=torch.bfloat16)
            if cfg.device.startswith("cuda")
            else contextlib.nullcontext()
        )
        with amp:
            loss = module(batch, seed=i)["loss"]
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()

    for i in range(cfg.train_warmup):
        step(i)
    _sync(cfg.device)
    if cfg.device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    ms = []
    for i in range(cfg.train_steps):
        _sync(cfg.device)
        t0 = time.perf_counter()
        step(100 + i)
        _sync(cfg.device)
        ms.append((time.perf_counter() - t0) * 1e3)
    out: dict[str, float] = {"step_ms_median": statistics.median(ms), "steps": len(ms)}
    if cfg.device.startswith("cuda"):
        out["peak_mem_gib"] = torch.cuda.max_memory_allocated() / 2**30
    return out


def bench_training(
    build: Callable[[], Any], kind: ModelName, cfg: BenchConfig, deadline: float
) -> dict[str, Any]:
    """Standard vs shared observation for each Delta_max, full fine-tuning and LoRA."""
    trainable = trainable_module()
    out: dict[str, Any] = {}
    regimes = [r for r, on in (("full", cfg.full_finetune), ("lora", cfg.lora)) if on]
    for regime in regimes:
        res: dict[str, Any] = {}
        policy = module = opt = None
        try:
            policy = build()
            policy.train()
            if regime == "lora":
                policy = _lora_wrap(policy)
            module = trainable(policy)
            params = [p for p in module.parameters() if p.requires_grad]
            res["trainable_params"] = sum(p.numel() for p in params)
            opt = torch.optim.AdamW(params, lr=1e-5, foreach=True)
            for dmax in cfg.max_offsets:
                row: dict[str, Any] = {"effective_batch": cfg.train_batch * (dmax + 1)}
                for mode in ("standard", "shared"):
                    if time.perf_counter() > deadline:
                        row[mode] = {"skipped": "time budget"}
                        continue
                    b, n = (
                        (cfg.train_batch * (dmax + 1), None)
                        if mode == "standard"
                        else (cfg.train_batch, dmax + 1)
                    )
                    try:
                        row[mode] = bench_train_step(
                            module, train_batch(policy, kind, b, n, 7), cfg, opt
                        )
                    except torch.OutOfMemoryError as e:
                        row[mode] = _error(e)
                        opt.zero_grad(set_to_none=True)
                        torch.cuda.empty_cache()
                if "step_ms_median" in row.get("standard", {}) and "step_ms_median" in row.get(
                    "shared", {}
                ):
                    row["speedup"] = (
                        row["standard"]["step_ms_median"] / row["shared"]["step_ms_median"]
                    )
                res[f"dmax_{dmax}"] = row
        except Exception as e:  # noqa: BLE001
            res.update(_error(e))
            res["trace"] = traceback.format_exc(limit=3)[-800:]
        finally:
            del policy, module, opt
            if cfg.device.startswith("cuda"):
                torch.cuda.empty_cache()
        out[regime] = res
    return out


# ---------------------------------------------------------------- driver


def environment(cfg: BenchConfig) -> dict[str, Any]:
    env: dict[str, Any] = {
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "python": platform.python_version(),
        "device": cfg.device,
    }
    with contextlib.suppress(Exception):
        import lerobot

        env["lerobot"] = getattr(lerobot, "__version__", None)
    try:
        q = ["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv"]
        env["nvidia_smi"] = subprocess.run(
            q, capture_output=True, text=True, timeout=20
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError) as e:
        env["nvidia_smi"] = f"unavailable ({type(e).__name__})"
    if torch.cuda.is_available() and cfg.device.startswith("cuda"):
        env["gpu_name"] = torch.cuda.get_device_name()
    return env


def run(cfg: BenchConfig) -> dict[str, Any]:
    start = time.perf_counter()
    deadline = start + cfg.budget_s
    torch.manual_seed(cfg.seed)
    if cfg.device.startswith("cuda"):
        torch.backends.cuda.matmul.allow_tf32 = True
    tmp = tempfile.TemporaryDirectory(prefix="vlash-bench-gpu-")
    vlm_dir = Path(tmp.name) / "smolvlm"
    result: dict[str, Any] = {"config": asdict(cfg), "environment": environment(cfg), "models": {}}
    dtype = "float32" if cfg.tiny else "bfloat16"

    def builder(kind: ModelName) -> Callable[[], Any]:
        if kind == "pi05":
            return lambda: build_pi05(cfg.tiny, cfg.device, dtype)
        return lambda: build_smolvla(cfg.tiny, cfg.device, vlm_dir)

    parts: list[tuple[ModelName, str]] = [
        (m, p) for m in cfg.models for p in ("inference", "training")
    ]
    for kind, part in (bar := tqdm(parts, desc="bench gpu", unit="part")):
        bar.set_postfix_str(f"{kind} {part}")
        entry = result["models"].setdefault(kind, {})
        if kind == "smolvla" and "backbone" not in entry:
            entry["backbone"] = write_smolvlm(vlm_dir, cfg.tiny)
            entry["backbone_note"] = (
                "SmolVLAConfig defaults need HuggingFaceTB/SmolVLM2-500M-Video-Instruct from the hub "
                "(AutoConfig/AutoProcessor.from_pretrained); not downloaded: the config is rebuilt "
                "locally with the same shapes and a character tokenizer (random token ids)."
            )
        if kind == "pi05":
            entry["backbone"] = "PI05Config defaults" if not cfg.tiny else "tiny local gemma/SigLIP"
            entry["dtype"] = dtype
        else:
            entry["dtype"] = "float32 (LeRobot SmolVLA has no dtype switch)"
        if time.perf_counter() > deadline:
            entry[part] = {"skipped": "time budget"}
            continue
        t0 = time.perf_counter()
        try:
            if part == "inference":
                policy = builder(kind)()
                entry["params"] = sum(p.numel() for p in policy.parameters())
                entry["chunk_size"] = int(policy.config.chunk_size)
                entry[part] = bench_inference(policy, kind, cfg)
                del policy
                if cfg.device.startswith("cuda"):
                    torch.cuda.empty_cache()
            else:
                entry[part] = bench_training(builder(kind), kind, cfg, deadline)
        except Exception as e:  # noqa: BLE001
            entry[part] = _error(e)
        entry[part]["wall_s"] = time.perf_counter() - t0
    result["wall_s"] = time.perf_counter() - start
    tmp.cleanup()
    return result


def _fmt(x: Any, nd: int = 1) -> str:
    return f"{x:.{nd}f}" if isinstance(x, (int, float)) else "-"


def table(result: dict[str, Any]) -> str:
    lines = [
        f"device: {result['environment'].get('nvidia_smi') or result['environment']['device']}"
    ]
    lines.append(f"{'model':8} {'variant':9} {'sync p50':>9} {'p99':>7} {'vlash p50':>9} {'ratio':>6} "
                 f"{'rtc p50':>8} {'D+2L':>7} {'2L':>6} {'speedup':>7}")  # fmt: skip
    for kind, entry in result["models"].items():
        inf = entry.get("inference", {})
        for variant in ("eager", "compiled"):
            r = inf.get(variant)
            if not isinstance(r, dict) or "sync" not in r:
                if isinstance(r, dict):
                    lines.append(
                        f"{kind:8} {variant:9} {str(r.get('error', r.get('skipped', '-')))[:60]}"
                    )
                continue
            rea = r["reaction_p50"]
            rtc = r.get("rtc", {})
            lines.append(
                f"{kind:8} {variant:9} {_fmt(r['sync']['p50_ms']):>9} {_fmt(r['sync']['p99_ms']):>7} "
                f"{_fmt(r['vlash']['p50_ms']):>9} {_fmt(r['vlash_over_sync_p50'], 3):>6} "
                f"{_fmt(rtc.get('p50_ms')):>8} {_fmt(rea['sync_D_plus_2L_ms'], 0):>7} "
                f"{_fmt(rea['vlash_2L_ms'], 0):>6} {_fmt(rea['speedup'], 2):>7}"
            )
    lines.append(f"{'model':8} {'regime':6} {'dmax':>4} {'std ms':>8} {'shared ms':>9} {'speedup':>7} "
                 f"{'std GiB':>7} {'shr GiB':>7}")  # fmt: skip
    for kind, entry in result["models"].items():
        for regime, res in entry.get("training", {}).items():
            if not isinstance(res, dict):
                continue
            if "error" in res:
                lines.append(f"{kind:8} {regime:6} {res['error'][:60]}")
            for key, row in res.items():
                if not key.startswith("dmax_"):
                    continue
                st, sh = row.get("standard", {}), row.get("shared", {})
                lines.append(
                    f"{kind:8} {regime:6} {key[5:]:>4} {_fmt(st.get('step_ms_median')):>8} "
                    f"{_fmt(sh.get('step_ms_median')):>9} {_fmt(row.get('speedup'), 2):>7} "
                    f"{_fmt(st.get('peak_mem_gib')):>7} {_fmt(sh.get('peak_mem_gib')):>7}"
                )
    lines.append(f"wall: {result['wall_s']:.0f} s")
    return "\n".join(lines)


@dataclass(frozen=True)
class GpuBenchConfig:
    """`vlash bench gpu`: full-size pi0.5 / SmolVLA latency and fine-tuning step time on one GPU."""

    json: str | None = None  # write all figures to this file
    tiny: bool = False  # tiny local models on CPU (smoke test)
    device: str | None = None  # torch device (default cuda; cpu with --tiny)
    models: tuple[ModelName, ...] | None = None  # comma list of pi05,smolvla (default: both)
    calls: int | None = None  # timed inference calls per method (default 100; 5 with --tiny)
    no_compile: bool = False  # do not torch.compile the models
    compile_mode: str | None = None  # torch.compile mode (default "default")
    no_lora: bool = False  # skip LoRA fine-tuning
    no_full: bool = False  # skip full fine-tuning
    train_batch: int | None = None  # B: samples per step in shared mode (default 2)
    # parts that would start after this many seconds are skipped (default 420; 110 with --tiny)
    budget_s: float | None = None


def parse_args(argv: list[str] | None) -> tuple[BenchConfig, str | None]:
    a = parse(GpuBenchConfig, argv, prog="vlash bench gpu")
    cfg = tiny_config() if a.tiny else BenchConfig()
    over: dict[str, Any] = {}
    if a.device:
        over["device"] = a.device
    if a.models:
        over["models"] = a.models
    for k in ("calls", "compile_mode", "train_batch", "budget_s"):
        if getattr(a, k) is not None:
            over[k] = getattr(a, k)
    if a.no_compile:
        over["compile"] = False
    if a.no_lora:
        over["lora"] = False
    if a.no_full:
        over["full_finetune"] = False
    return BenchConfig(**{**asdict(cfg), **over}), a.json


def main(argv: list[str] | None = None) -> int:
    cfg, path = parse_args(argv)
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        print("vlash bench gpu: CUDA is not available (use --tiny for the CPU smoke test)")
        return 2
    result = run(cfg)
    print(table(result))
    write_json(path, result)
    return 0


def iter_errors(result: dict[str, Any]) -> Iterator[str]:
    """Every 'error' entry in the result (tests and CI)."""

    def walk(x: Any, where: str) -> Iterator[str]:
        if isinstance(x, dict):
            for k, v in x.items():
                if k == "error":
                    yield f"{where}: {v}"
                else:
                    yield from walk(v, f"{where}.{k}")

    yield from walk(result, "result")
