"""`vlash train CONFIG.yaml [--a.b=c ...]`: fine-tune a policy with offsets.
`vlash train a2c2 [CONFIG.yaml] --base_path=CKPT [--a.b=c ...]`: train A2C2's per-tick
correction head on a frozen base checkpoint (`vlash.training.a2c2`).

Multi-process (GPU: nccl; a machine without CUDA: gloo, picked by the trainer):
`torchrun --nproc_per_node N -m vlash.cli train CONFIG.yaml` or
`accelerate launch --multi_gpu --num_processes N -m vlash.cli train CONFIG.yaml`
(accelerate's torchrun launcher, on CPU too; `accelerate launch --cpu --num_processes N`
starts one process: accelerate runs several CPU processes only through mpirun).
"""

from __future__ import annotations

import os
import sys

from vlash.cli_args import parse as parse_args
from vlash.training.config import TrainConfig


def parse(argv: list[str] | None) -> TrainConfig:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("--"):  # vlash train CONFIG.yaml [--a.b=c ...]
        argv[0] = f"--config_path={argv[0]}"
    return parse_args(TrainConfig, argv, prog="vlash train")


def main(argv: list[str] | None = None) -> int:
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    if argv and argv[0] == "a2c2":
        from vlash.training import a2c2

        return a2c2.main(argv[1:])
    cfg = parse(argv)
    from vlash.training import trainer

    result = trainer.train(cfg)
    if os.environ.get("RANK", "0") != "0":
        return 0  # one summary per run: the main process prints it
    if result.losses:
        on = f" on {result.world_size} processes" if result.world_size > 1 else ""
        print(
            f"trained steps {result.start_step}..{result.step}{on}, last loss {result.losses[-1]:.4f}; output: {result.output_dir}"
        )
    else:
        print(f"nothing to do: already at step {result.step}; output: {result.output_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
