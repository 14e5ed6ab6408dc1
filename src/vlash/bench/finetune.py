"""`vlash bench finetune`: time per optimizer step, standard vs shared-observation fine-tuning.

At the same effective batch (B * (Delta_max + 1) (state, chunk) targets per step):

    standard  physical batch 4 * (Delta_max + 1), one offset each: [o | s, A]          x 16
    shared    physical batch 4, all Delta_max + 1 offsets packed:  [o | s,A | s,A ...] x 4

on a pi0-shaped `SmallVLA` (~600 observation tokens: 2 cameras x 256 patches + 88 text
tokens; 50 state + action tokens per branch), narrower and shallower than pi0 so that it
runs on a CPU, the token counts kept. Both variants are timed alternately in one run, with
the same model, optimizer and attention code. The token-count limit of the speedup at
Delta_max = 3 is 16 * 650 / (4 * 800) = 3.25 for the linear layers (which dominate at pi0's
width); a dense masked attention would cap at 16 * 650^2 / (4 * 800^2) = 2.64, while the
block-sparse `packed_attention` used here scores 16 * (600^2 + 50 * 650) / (4 * (600^2 + 200 * 650)) = 3.2.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass, replace
from typing import Literal

import torch
from tqdm import tqdm

from vlash.cli_args import parse
from vlash.core import features as _features
from vlash.policies import small_vla as _small_vla

Attention = Literal["packed", "mask"]
"""`packed_attention` (block-sparse) or a dense masked attention."""


@dataclass(frozen=True)
class BenchConfig:
    per_device_batch: int = 4
    max_offset: int = 3
    table_offsets: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7)
    width: int = 256
    depth: int = 2
    heads: int = 4
    warmup: int = 1
    repeats: int = 5
    attention: str = "packed"
    threads: int | None = None
    seed: int = 0


def pi0_shaped(width: int, depth: int, heads: int, attention: str) -> _small_vla.SmallVLAConfig:
    """600 observation tokens (2 x (64/4)^2 image + 88 text), 1 + 49 suffix tokens."""
    return _small_vla.SmallVLAConfig(
        state_dim=32,
        action_dim=32,
        horizon=49,
        num_cameras=2,
        image_size=64,
        patch_size=4,
        max_text_len=88,
        width=width,
        depth=depth,
        heads=heads,
        attention=attention,  # type: ignore[arg-type]
    )


def make_batch(
    cfg: _small_vla.SmallVLAConfig, batch: int, branches: int, g: torch.Generator
) -> dict:
    ids = torch.randint(1, 257, (batch, cfg.max_text_len), generator=g)
    return {
        "images": torch.rand(
            batch, cfg.num_cameras, 3, cfg.image_size, cfg.image_size, generator=g
        ),
        "text_ids": ids,
        "text_valid": torch.ones_like(ids, dtype=torch.bool),
        _features.STATE: torch.randn(batch, branches, cfg.state_dim, generator=g),
        _features.ACTION: torch.randn(batch, branches, cfg.horizon, cfg.action_dim, generator=g),
    }


def _step(
    model: _small_vla.SmallVLA, opt: torch.optim.Optimizer, batch: dict, g: torch.Generator
) -> tuple[float, float]:
    """One optimizer step; (wall seconds, process CPU seconds). CPU time is not inflated when
    other processes share the cores; wall time is what a dedicated machine shows."""
    t0, c0 = time.perf_counter(), time.process_time()
    opt.zero_grad(set_to_none=True)
    model.loss(batch, generator=g).loss.backward()
    opt.step()
    return time.perf_counter() - t0, time.process_time() - c0


def measure(bc: BenchConfig, dmax: int, progress: tqdm | None = None) -> dict:
    """Alternate standard and shared steps at Delta_max = dmax; median seconds per step."""
    cfg = pi0_shaped(bc.width, bc.depth, bc.heads, bc.attention)
    g = torch.Generator().manual_seed(bc.seed)
    torch.manual_seed(bc.seed)
    model = _small_vla.SmallVLA(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=5e-5, betas=(0.9, 0.95), weight_decay=1e-10)
    n = dmax + 1
    standard = make_batch(cfg, bc.per_device_batch * n, 1, g)
    shared = make_batch(cfg, bc.per_device_batch, n, g)
    times: dict[str, list[float]] = {"standard": [], "shared": []}
    cpu: dict[str, list[float]] = {"standard": [], "shared": []}
    for i in range(bc.warmup + bc.repeats):
        for name, batch in (("standard", standard), ("shared", shared)):
            dt, dc = _step(model, opt, batch, g)
            if i >= bc.warmup:
                times[name].append(dt)
                cpu[name].append(dc)
            if progress is not None:
                progress.update(1)
    # Best-of-N is the primary estimate (background load only ever adds time); medians are kept.
    std_ms, sh_ms = 1e3 * min(times["standard"]), 1e3 * min(times["shared"])
    std_med, sh_med = (
        1e3 * statistics.median(times["standard"]),
        1e3 * statistics.median(times["shared"]),
    )
    return {
        "max_offset": dmax,
        "effective_batch": bc.per_device_batch * n,
        "standard_ms": std_ms,
        "shared_ms": sh_ms,
        "speedup": std_ms / sh_ms,
        "standard_median_ms": std_med,
        "shared_median_ms": sh_med,
        "speedup_median": std_med / sh_med,
        "standard_cpu_ms": 1e3 * min(cpu["standard"]),
        "shared_cpu_ms": 1e3 * min(cpu["shared"]),
        "speedup_cpu_time": min(cpu["standard"]) / min(cpu["shared"]),
        "standard_tokens_per_step": bc.per_device_batch * n * (cfg.prefix_len + cfg.branch_len),
        "shared_tokens_per_step": bc.per_device_batch * (cfg.prefix_len + n * cfg.branch_len),
        "standard_samples_ms": [1e3 * t for t in times["standard"]],
        "shared_samples_ms": [1e3 * t for t in times["shared"]],
    }


def run(bc: BenchConfig) -> dict:
    if bc.threads:
        torch.set_num_threads(bc.threads)
    offsets = sorted(set(bc.table_offsets) | {bc.max_offset})
    total = len(offsets) * 2 * (bc.warmup + bc.repeats)
    rows = {}
    with tqdm(total=total, desc="bench finetune", unit="step") as bar:
        for d in offsets:
            bar.set_postfix(dmax=d)
            rows[d] = measure(bc, d, bar)
    cfg = pi0_shaped(bc.width, bc.depth, bc.heads, bc.attention)
    return {
        "speedup": rows[bc.max_offset]["speedup"],
        "speedup_by_dmax": {str(d): rows[d]["speedup"] for d in offsets},
        "speedup_median": rows[bc.max_offset]["speedup_median"],
        "speedup_cpu_time": rows[bc.max_offset]["speedup_cpu_time"],
        "speedup_cpu_time_by_dmax": {str(d): rows[d]["speedup_cpu_time"] for d in offsets},
        "load_average": list(os.getloadavg()),
        "estimator": "min over repeats (median also reported)",
        "rows": [rows[d] for d in offsets],
        "config": asdict(bc),
        "model": {
            "prefix_tokens": cfg.prefix_len,
            "branch_tokens": cfg.branch_len,
            "parameters": sum(p.numel() for p in _small_vla.SmallVLA(cfg).parameters()),
        },
        "device": {
            "kind": "cpu",
            "threads": torch.get_num_threads(),
            "processor": platform.processor(),
        },
        "torch": torch.__version__,
    }


def format_table(result: dict) -> str:
    lines = [
        "wall ms: best of N per step (median in brackets); cpu: process CPU time, best of N",
        f"{'Dmax':>4} {'eff.batch':>9} {'standard ms':>18} {'shared ms':>18} {'speedup':>15} {'cpu speedup':>12}",
    ]
    for r in result["rows"]:
        lines.append(
            f"{r['max_offset']:>4} {r['effective_batch']:>9} "
            f"{r['standard_ms']:>8.1f} ({r['standard_median_ms']:>7.1f}) "
            f"{r['shared_ms']:>8.1f} ({r['shared_median_ms']:>7.1f}) "
            f"{r['speedup']:>6.2f}x ({r['speedup_median']:.2f}x) {r['speedup_cpu_time']:>11.2f}x"
        )
    lines.append(
        f"speedup at Dmax={result['config']['max_offset']}: {result['speedup']:.2f}x wall, "
        f"{result['speedup_cpu_time']:.2f}x CPU time (paper: 3.26x on 4xH100); load average "
        + ", ".join(f"{x:.1f}" for x in result["load_average"])
    )
    return "\n".join(lines)


@dataclass(frozen=True)
class FinetuneBenchConfig:
    """`vlash bench finetune`: time per optimizer step, standard vs shared-observation fine-tuning."""

    json: str | None = None  # write results to this JSON file
    quick: bool = False  # narrower model, fewer repeats, Dmax 1..4
    max_offset: int = 3  # Delta_max of the headline speed-up
    batch: int = 4  # physical batch of the shared variant
    width: int | None = None  # model width (default 256; 128 with --quick)
    depth: int | None = None  # transformer blocks (default 2; 1 with --quick)
    repeats: int | None = None  # timed repeats per variant (default 5; 3 with --quick)
    attention: Attention = "packed"  # block-sparse packed or dense masked
    threads: int | None = None  # torch threads (default: torch's)
    table: tuple[int, ...] | None = None  # Dmax values of the table


def parse_args(argv: list[str] | None) -> tuple[BenchConfig, str | None]:
    a = parse(FinetuneBenchConfig, argv, prog="vlash bench finetune")
    bc = BenchConfig(
        per_device_batch=a.batch, max_offset=a.max_offset, attention=a.attention, threads=a.threads
    )
    if a.quick:
        bc = replace(bc, width=128, depth=1, repeats=3, table_offsets=(1, 2, 3, 4))
    bc = replace(
        bc,
        width=a.width or bc.width,
        depth=a.depth or bc.depth,
        repeats=a.repeats or bc.repeats,
        table_offsets=a.table or bc.table_offsets,
    )
    return bc, a.json


def main(argv: list[str] | None = None) -> int:
    bc, json_path = parse_args(argv)
    result = run(bc)
    print(format_table(result))
    if json_path:
        with open(json_path, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
