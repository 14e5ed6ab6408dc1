"""Trainer: exact resume (also after kill -9), LoRA checkpoints, packed DDP gradient sync,
the checkpoint layout (last symlink, keep_last_n), and the flow mixer through the same loop."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import safetensors.torch
import torch

from vlash.core import features
from vlash.policies import pretrained
from vlash.policies import small_vla as sv
from vlash.training import checkpoint, trainer
from vlash.training.config import (
    DatasetConfig,
    LoRAConfig,
    OptimizerConfig,
    PolicyConfig,
    TrainConfig,
)

SRC = Path(__file__).resolve().parents[2] / "src"


def _cfg(out, **kw) -> TrainConfig:
    base = TrainConfig(
        dataset=DatasetConfig(
            kind="synthetic",
            max_offset=2,
            shared_observation=True,
            synthetic_episodes=4,
            synthetic_length=12,
        ),
        policy=PolicyConfig(
            horizon=4, image_size=16, patch_size=8, max_text_len=8, width=32, depth=1, heads=2
        ),
        # a schedule independent of --steps: the resume tests extend runs (3 -> 6 steps)
        optimizer=OptimizerConfig(
            lr=1e-3, warmup_steps=2, decay_steps=20, decay_lr=1e-4, scale_to_steps=False
        ),
        output_dir=str(out),
        steps=6,
        batch_size=4,
        save_every=3,
        log_every=1,
        cpu=True,
        progress=False,
    )
    return replace(base, **kw)


def _losses(out) -> list[tuple[int, float]]:
    return [
        (r["step"], r["loss"])
        for r in map(json.loads, (Path(out) / "metrics.jsonl").read_text().splitlines())
    ]


def test_resume_continues_the_loss_curve_exactly(tmp_path):
    ref = trainer.train(_cfg(tmp_path / "ref"))
    assert ref.start_step == 0 and len(ref.losses) == 6
    trainer.train(_cfg(tmp_path / "b", steps=3))
    resumed = trainer.train(_cfg(tmp_path / "b"))
    assert resumed.start_step == 3
    assert [s for s, _ in _losses(tmp_path / "b")] == list(range(1, 7))
    np.testing.assert_allclose([x for _, x in _losses(tmp_path / "b")], ref.losses, rtol=1e-6)
    a = safetensors.torch.load_file(
        str(tmp_path / "ref/checkpoints/000006/training_state/model.safetensors")
    )
    b = safetensors.torch.load_file(
        str(tmp_path / "b/checkpoints/000006/training_state/model.safetensors")
    )
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-6, atol=1e-7)


def test_kill_9_mid_run_then_resume_loses_nothing(tmp_path):
    out = tmp_path / "killed"
    args = [
        sys.executable, "-m", "vlash.training.cli",
        f"--output_dir={out}", "--steps=100000", "--save_every=3", "--log_every=1", "--cpu=true", "--progress=false",
        "--batch_size=4", "--dataset.max_offset=2", "--dataset.synthetic_episodes=4", "--dataset.synthetic_length=12",
        "--policy.horizon=4", "--policy.image_size=16", "--policy.patch_size=8", "--policy.max_text_len=8",
        "--policy.width=32", "--policy.depth=1", "--policy.heads=2",
        "--optimizer.lr=1e-3", "--optimizer.warmup_steps=2", "--optimizer.decay_steps=20", "--optimizer.decay_lr=1e-4",
    ]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(SRC))
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while (
            checkpoint.last_checkpoint(out) is None or int(checkpoint.last_checkpoint(out).name) < 6
        ):
            assert proc.poll() is None and time.time() < deadline
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    last = int(checkpoint.last_checkpoint(out).name)
    total = last + 3
    resumed = trainer.train(_cfg(out, steps=total))
    assert resumed.start_step == last
    ref = trainer.train(_cfg(tmp_path / "ref", steps=total))
    steps, losses = zip(*_losses(out), strict=True)
    assert list(steps) == list(range(1, total + 1))
    np.testing.assert_allclose(losses, ref.losses, rtol=1e-5)


def test_lora_checkpoint_resume_applies_adapters_once(tmp_path):
    lora = LoRAConfig(
        enabled=True, r=4, alpha=8, target_modules=("qkv", "proj"), modules_to_save=("action_out",)
    )
    cfg = _cfg(tmp_path / "lora", lora=lora, steps=3)
    trainer.train(cfg)
    res = trainer.train(replace(cfg, steps=6))
    assert res.start_step == 3
    ck = tmp_path / "lora/checkpoints/000006"
    weights = safetensors.torch.load_file(str(ck / "training_state/model.safetensors"))
    assert any("lora_A" in k for k in weights)
    assert not any(k.count("base_model") > 1 or k.count("lora_A") > 1 for k in weights)
    assert (ck / "pretrained_model/adapter/adapter_config.json").exists()
    # merged weights load into a plain SmallVLA (no adapter keys) and match the adapted model
    loaded, _ = pretrained.load(ck)
    model, norm = loaded.model, loaded.normalizer
    built = trainer.build_dataset(cfg)
    from vlash.training import modules

    adapted = modules.build_trainable(cfg, built, trainer.action_space(cfg, built))
    adapted.load_state_dict(weights)
    batch = torch.utils.data.default_collate([built[i] for i in range(4)])
    inputs = sv.prepare_batch(batch, model.config, norm)
    noise = torch.randn(inputs[features.ACTION].shape)
    t = torch.rand(inputs[features.ACTION].shape[:2])
    adapted.eval()
    model.eval()
    torch.testing.assert_close(
        model.loss(inputs, noise, t).loss,
        adapted.model.loss(inputs, noise, t).loss,
        rtol=1e-4,
        atol=1e-5,
    )
    frozen = [n for n, p in adapted.named_parameters() if not p.requires_grad]
    assert any("qkv.base_layer" in n for n in frozen)


_DDP_SCRIPT = """
import sys, torch
sys.path.insert(0, {tests!r})
from test_trainer import _cfg
from vlash.training import modules, trainer
out, rank = sys.argv[1], int(sys.argv[2])
cfg = _cfg(out + "/run", steps=2, save_every=100, grad_accum=2, batch_size=2)
torch.manual_seed(cfg.seed)
ds = trainer.build_dataset(cfg)
init = modules.build_trainable(cfg, ds, trainer.action_space(cfg, ds)).state_dict()
res = trainer.train(cfg)
data = trainer.ShardedBatches(trainer.build_dataset(cfg), 2, rank, 2, cfg.seed).indices(0).tolist()
params = {{k: v.detach().clone() for k, v in res.module.state_dict().items()}}
torch.save(dict(init=init, params=params, rank=rank, world=res.world_size, data=data), out + f"/rank{{rank}}.pt")
"""


def test_two_gloo_processes_agree_on_parameters_after_packed_steps(tmp_path):
    tests = str(Path(__file__).resolve().parent)
    script = tmp_path / "ddp.py"
    script.write_text(_DDP_SCRIPT.format(tests=tests))
    port = str(29500 + os.getpid() % 1000)
    procs = []
    for rank in range(2):
        env = dict(
            os.environ, PYTHONPATH=str(SRC), WORLD_SIZE="2", RANK=str(rank), LOCAL_RANK=str(rank),
            LOCAL_WORLD_SIZE="2", MASTER_ADDR="127.0.0.1", MASTER_PORT=port, OMP_NUM_THREADS="1",
        )  # fmt: skip
        procs.append(
            subprocess.Popen(
                [sys.executable, str(script), str(tmp_path), str(rank)],
                env=env,
                stderr=subprocess.PIPE,
            )
        )
    errs = [p.communicate(timeout=100)[1].decode()[-2000:] for p in procs]
    assert all(p.returncode == 0 for p in procs), errs
    p0, p1 = (torch.load(tmp_path / f"rank{r}.pt") for r in range(2))
    init = p0["init"]
    assert p0["world"] == 2 and p0["rank"] == 0 and p1["rank"] == 1
    assert p0["data"] != p1["data"]  # the ranks trained on different shards...
    for k in p0["params"]:
        assert torch.equal(p0["params"][k], p1["params"][k]), k  # ...yet hold identical parameters
    assert any(not torch.equal(p0["params"][k], init[k]) for k in init)
