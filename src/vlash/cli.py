"""The `vlash` command. Subcommands import their modules lazily so `vlash demo` starts fast.

vlash demo [--key=value ...]          four modes, shipped flow checkpoint, wall clock
vlash bench engine [--json FILE]      runtime overhead and control jitter
vlash bench finetune [--json FILE]    shared-observation training speed-up
vlash bench delays [--json FILE]      success vs delay on the dynamic tasks
vlash train CONFIG.yaml [--a.b=c ...] fine-tune with offsets
"""

from __future__ import annotations

import importlib
import sys

BENCHES = {
    "engine": "vlash.bench.engine",
    "finetune": "vlash.bench.finetune",
    "delays": "vlash.bench.delays",
}


def _usage() -> int:
    print(__doc__.strip())
    return 2


def _bench(argv: list[str]) -> int:
    if not argv or argv[0] not in BENCHES:
        print(f"usage: vlash bench {{{','.join(BENCHES)}}} [options]", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(BENCHES[argv[0]])
    except ModuleNotFoundError as e:
        if e.name == BENCHES[argv[0]]:
            print(f"vlash bench {argv[0]} is not available in this version", file=sys.stderr)
            return 2
        raise
    return int(module.main(argv[1:]) or 0)


def _demo(argv: list[str]) -> int:
    import draccus

    from vlash.demo import DemoConfig, run_demo

    run_demo(draccus.parse(DemoConfig, args=argv, prog="vlash demo"))
    return 0


def _train(argv: list[str]) -> int:
    try:
        module = importlib.import_module("vlash.training.cli")
    except ModuleNotFoundError as e:
        if e.name == "vlash.training.cli":
            print("vlash train is not available in this version", file=sys.stderr)
            return 2
        raise
    return int(module.main(argv) or 0)


COMMANDS = {"demo": _demo, "bench": _bench, "train": _train}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        return _usage()
    return COMMANDS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
