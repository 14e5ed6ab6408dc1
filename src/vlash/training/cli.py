"""`vlash train CONFIG.yaml [--a.b=c ...]`: fine-tune a policy with offsets.
`vlash train a2c2 [CONFIG.yaml] --base_path=CKPT [--a.b=c ...]`: train A2C2's per-tick
correction head on a frozen base checkpoint (`vlash.training.a2c2`).

Multi-process: `accelerate launch --num_processes N -m vlash.training.cli CONFIG.yaml`.
"""

from __future__ import annotations

import sys

import draccus

from vlash.training.config import TrainConfig


def parse(argv: list[str] | None) -> TrainConfig:
    argv = list(sys.argv[1:] if argv is None else argv)
    path = argv.pop(0) if argv and not argv[0].startswith("--") else None
    return draccus.parse(config_class=TrainConfig, config_path=path, args=argv)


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
    if result.losses:
        print(
            f"trained steps {result.start_step}..{result.step}, last loss {result.losses[-1]:.4f}; output: {result.output_dir}"
        )
    else:
        print(f"nothing to do: already at step {result.step}; output: {result.output_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
