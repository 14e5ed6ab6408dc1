"""The `vlash` command. Subcommands import their modules lazily so `vlash demo` starts fast.
Every subcommand parses one grammar (draccus, as LeRobot's CLIs: `--a.b=c`,
`--config_path=FILE.yaml`, `--help` lists every option; `vlash.cli_args`).

vlash demo [--key=value ...]          four modes, shipped flow checkpoint, wall clock
vlash demo scripted [--key=value ...] four modes, scripted policy on a 2-joint reacher
vlash bench engine [--json=FILE]      runtime overhead and control jitter
vlash bench finetune [--json=FILE]    shared-observation training speed-up
vlash bench delays [--study[=H]] [--json=FILE]  every async method vs delay, dynamic tasks
vlash bench manipulation [--quick] [--json=FILE]  MuJoCo pick/stack/sort: delay x quantization
vlash bench gpu [--json=FILE]         full-size pi0.5 / SmolVLA latency and fine-tuning (GPU)
vlash bench reaction [--quick] [--json=FILE]  reaction latency per mode, measured (wall clock)
vlash bench rtc [--json=FILE]         RTC's guidance cost and chunk-boundary smoothness
vlash bench serve [--quick] [--json=FILE]  remote inference vs LeRobot's gRPC stack (loopback)
vlash train CONFIG.yaml [--a.b=c ...] fine-tune with offsets (vlash train a2c2 ...: A2C2's head)
vlash eval --env=ID|module:factory --policy=CKPT [--methods=...]  success vs delay, gymnasium env
vlash eval --env.type=libero|pusht|aloha|... --policy.path=CKPT [--config_path=YAML]  LeRobot's envs
vlash calibrate --repo_id=ORG/NAME|--env=ID --kinds=...  fit the roll-forward's units from data
vlash run --robot.type=... --policy.path=... [--a.b=c ...]  deploy on a LeRobot robot
vlash serve --policy.path=... [--host=127.0.0.1] [--port=8765]  serve a policy (run --server=HOST:PORT)
"""

from __future__ import annotations

import importlib
import sys

BENCHES = {
    "engine": "vlash.bench.engine",
    "finetune": "vlash.bench.finetune",
    "delays": "vlash.bench.delays",
    "manipulation": "vlash.bench.manipulation",
    "gpu": "vlash.bench.gpu",
    "reaction": "vlash.bench.reaction",
    "rtc": "vlash.bench.rtc",
    "serve": "vlash.bench.serve",
}


def _usage() -> int:
    print(__doc__.strip())
    return 2


def _bench(argv: list[str]) -> int:
    if not argv or argv[0] not in BENCHES:
        print(f"usage: vlash bench {{{','.join(BENCHES)}}} [options]", file=sys.stderr)
        return 2
    module = importlib.import_module(BENCHES[argv[0]])
    return int(module.main(argv[1:]) or 0)


def _demo(argv: list[str]) -> int:
    from vlash.cli_args import parse

    if argv and argv[0] == "scripted":
        from vlash.demo import scripted

        scripted.run(parse(scripted.ScriptedDemoConfig, argv[1:], prog="vlash demo scripted"))
    else:
        from vlash.demo import flow

        flow.run(parse(flow.FlowDemoConfig, argv, prog="vlash demo"))
    return 0


def _train(argv: list[str]) -> int:
    from vlash.training import cli as train_cli

    return int(train_cli.main(argv) or 0)


def _lerobot_grammar(argv: list[str]) -> bool:
    """`vlash eval`'s LeRobot grammar: an `--env.*` option, or a config YAML whose `env` is a
    mapping (a LeRobot EnvConfig); else the gymnasium one (`--env=ID`)."""
    if any(a.startswith("--env.") for a in argv):
        return True
    import yaml

    for i, a in enumerate(argv):
        name, eq, value = a.partition("=")
        if name in ("--config", "--config_path"):
            path = value if eq else (argv[i + 1] if i + 1 < len(argv) else "")
            try:
                with open(path) as f:
                    return isinstance((yaml.safe_load(f) or {}).get("env"), dict)
            except (OSError, AttributeError, yaml.YAMLError):
                return name == "--config"  # unreadable: the grammar that says so
    return False


def _eval(argv: list[str]) -> int:
    if _lerobot_grammar(argv):
        from vlash.evaluate import lerobot_env  # LeRobot's EnvConfig registry and make_env

        return lerobot_env.main(argv)
    from vlash.evaluate import gym_eval

    return gym_eval.main(argv)


def _calibrate(argv: list[str]) -> int:
    from vlash.evaluate import calibration

    return int(calibration.main(argv) or 0)


def _run(argv: list[str]) -> int:
    from vlash.deploy import run as deploy_run

    return deploy_run.main(argv)


def _serve(argv: list[str]) -> int:
    from vlash.serve import command

    return command.main(argv)


COMMANDS = {
    "demo": _demo,
    "bench": _bench,
    "train": _train,
    "run": _run,
    "eval": _eval,
    "calibrate": _calibrate,
    "serve": _serve,
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        return _usage()
    return COMMANDS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
