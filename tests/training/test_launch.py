"""Multi-process training as users launch it: torchrun and accelerate launch through the CLI.

On a machine without CUDA the trainer picks gloo itself (no ``--cpu`` flag); processes that a
launcher started but that did not form one group refuse to train, instead of running as
independent trainings that overwrite each other's checkpoints.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from vlash.training import trainer
from vlash.training.config import TrainConfig

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _train_argv(out: Path) -> list[str]:
    return [
        "-m",
        "vlash.cli",
        "train",
        str(ROOT / "configs/train/small_vla_async.yaml"),
        "--steps=2",
        "--save_every=2",
        "--log_every=1",
        "--progress=false",
        f"--output_dir={out}",
    ]


def _check_one_run_of_two(out: Path, proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpts = out / "checkpoints"
    assert sorted(d.name for d in ckpts.iterdir() if d.name != "last") == ["000002"]
    state = json.loads((ckpts / "000002" / "training_state" / "training_step.json").read_text())
    assert state["world_size"] == 2
    logged = [json.loads(line)["step"] for line in (out / "metrics.jsonl").open()]
    assert logged == [1, 2]  # one main process wrote the log, not two
    assert proc.stdout.count("trained steps 0..2 on 2 processes") == 1


@pytest.mark.skipif(torch.cuda.is_available(), reason="the CPU path: a machine without CUDA")
def test_torchrun_through_the_cli_trains_one_group_on_cpu(tmp_path):
    out = tmp_path / "run"
    port = str(29600 + os.getpid() % 1000)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [str(BIN / "torchrun"), "--nproc_per_node=2", f"--master_port={port}", *_train_argv(out)],
        capture_output=True, text=True, timeout=110, env=env, cwd=ROOT,
    )  # fmt: skip
    _check_one_run_of_two(out, proc)


@pytest.mark.skipif(torch.cuda.is_available(), reason="the CPU path: a machine without CUDA")
def test_accelerate_launch_through_the_cli_trains_one_group_on_cpu(tmp_path):
    out = tmp_path / "run"
    port = str(29700 + os.getpid() % 1000)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # --multi_gpu: accelerate's torchrun launcher (on CPU too; its --cpu starts one process)
    launch = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes=2"]
    proc = subprocess.run(
        [*launch, f"--main_process_port={port}", *_train_argv(out)],
        capture_output=True, text=True, timeout=110, env=env, cwd=ROOT,
    )  # fmt: skip
    _check_one_run_of_two(out, proc)


def test_ranks_that_did_not_form_one_group_refuse_to_train(monkeypatch, tmp_path):
    monkeypatch.setattr(trainer, "launched_world_size", lambda: 2)
    cfg = TrainConfig(output_dir=str(tmp_path / "run"), cpu=True)
    with pytest.raises(RuntimeError, match="formed a group of 1"):
        trainer.make_accelerator(cfg)
