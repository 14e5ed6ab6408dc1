"""The flow policy's cost on one CPU thread: inference at batch 1 (the reference Euler loop
over the modules, the fused torch path, the numpy kernel, and `infer` as the engine calls
it) and one training step (loss, backward, AdamW) at the configs' size and batch.

    python -m vlash.evaluate.speed [--checkpoint PATH] [--batch 256] [--json FILE]
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vlash.cli_args import parse
from vlash.core import flow
from vlash.report import machine, write_json

SHIPPED = Path(__file__).resolve().parents[1] / "assets" / "goalie-delta-offsets"


def _median_ms(fn: Callable[[], object], rounds: int = 15, calls: int = 40) -> float:
    for _ in range(10):
        fn()
    meds = []
    for _ in range(rounds):
        ts = []
        for _ in range(calls):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        meds.append(float(np.median(ts)))
    return float(np.median(meds)) * 1e3


@dataclass(frozen=True)
class SpeedConfig:
    """The flow policy's cost on one CPU thread: batch-1 inference and one training step."""

    checkpoint: str = str(SHIPPED)  # the flow checkpoint to time
    batch: int = 256  # training batch
    json: str | None = None  # write the results here


def main(argv: list[str] | None = None) -> int:
    from vlash.policies import pretrained

    cfg = parse(SpeedConfig, argv, prog="python -m vlash.evaluate.speed")
    load_before = os.getloadavg()
    torch.set_num_threads(1)
    policy, _ = pretrained.load(cfg.checkpoint)
    c = policy.cfg
    model = policy.model
    obs = {"observation.state": np.zeros((1, c.state_dim))}
    if c.env_dim:
        obs["observation.environment_state"] = np.zeros((1, c.env_dim))
    o, noise = torch.randn(1, c.state_dim + c.env_dim), torch.randn(1, c.horizon, c.action_dim)
    with torch.no_grad():
        infer = {
            "reference_ms": _median_ms(
                lambda: flow.euler_sample(lambda x, t: model(x, t, o), noise, c.num_steps)
            ),
            "fused_torch_ms": _median_ms(lambda: model.euler_sample(noise, o, c.num_steps)),
            "numpy_kernel_ms": _median_ms(lambda: model.numpy_sample(noise, o, c.num_steps)),
            "infer_ms": _median_ms(lambda: policy.infer(obs)),
        }
    policy.train()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    ob = torch.randn(cfg.batch, c.state_dim + c.env_dim)
    act = torch.randn(cfg.batch, c.horizon, c.action_dim)

    def step() -> None:
        opt.zero_grad()
        policy.loss(ob, act).backward()
        opt.step()

    train = {"batch": cfg.batch, "step_ms": _median_ms(step, rounds=5, calls=10)}
    params = sum(q.numel() for q in policy.parameters())
    payload = {
        "checkpoint": cfg.checkpoint,
        "parameters": params,
        "num_steps": c.num_steps,
        "inference_batch_1": infer,
        "training": train,
        "machine": machine(),
        "load_average_1_5_15_min": {"before": load_before, "after": os.getloadavg()},
    }
    for k, v in infer.items():
        print(f"batch-1 {k:16s} {v:7.3f}")
    print(f"training step (batch {cfg.batch}) {train['step_ms']:.1f} ms; {params} parameters")
    if cfg.json:
        write_json(cfg.json, payload)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
