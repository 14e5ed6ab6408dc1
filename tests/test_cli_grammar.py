"""One command-line grammar: every command parses through `vlash.cli_args.parse` (draccus),
none with argparse or its own draccus call; every option of every command has a help text;
every command's --help exits 0 and lists its options (and the valid method names where it
takes methods)."""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import importlib
import io
from pathlib import Path

import pytest
from draccus.wrappers import docstring

SRC = Path(__file__).resolve().parents[1] / "src" / "vlash"

COMMANDS: list[tuple[str, str, str]] = [
    # (how a user runs it, the module with its main / its config, the config class)
    ("vlash demo", "vlash.demo.flow", "FlowDemoConfig"),
    ("vlash demo scripted", "vlash.demo.scripted", "ScriptedDemoConfig"),
    ("vlash bench engine", "vlash.bench.engine", "EngineBenchConfig"),
    ("vlash bench finetune", "vlash.bench.finetune", "FinetuneBenchConfig"),
    ("vlash bench delays", "vlash.bench.delays", "DelaysBenchConfig"),
    ("vlash bench manipulation", "vlash.bench.manipulation", "ManipulationBenchConfig"),
    ("vlash bench manipulation merge", "vlash.bench.manipulation", "ManipulationMergeConfig"),
    ("vlash bench gpu", "vlash.bench.gpu", "GpuBenchConfig"),
    ("vlash bench reaction", "vlash.bench.reaction", "ReactionBenchConfig"),
    ("vlash bench rtc", "vlash.bench.rtc", "RTCBenchCLIConfig"),
    ("vlash bench serve", "vlash.bench.serve", "ServeBenchConfig"),
    ("vlash train", "vlash.training.config", "TrainConfig"),
    ("vlash train a2c2", "vlash.training.a2c2", "A2C2TrainConfig"),
    ("vlash eval", "vlash.evaluate.gym_eval", "GymEvalConfig"),
    ("vlash eval --env.type=pusht", "vlash.evaluate.lerobot_eval_config", "LeRobotEvalConfig"),
    ("vlash run", "vlash.deploy.config", "RunConfig"),
    ("vlash serve", "vlash.serve.command", "ServeConfig"),
    ("python -m vlash.bench.delays_train", "vlash.bench.delays_train", "DelaysTrainConfig"),
    ("python -m vlash.bench.image_train", "vlash.bench.image_train", "ImageTrainConfig"),
    ("python -m vlash.bench.image_offsets", "vlash.bench.image_offsets", "ImageOffsetsConfig"),
    ("python -m vlash.bench.monitor", "vlash.bench.monitor", "MonitorBenchConfig"),
    (
        "python -m vlash.bench.rollforward_error",
        "vlash.bench.rollforward_error",
        "RollforwardErrorConfig",
    ),
    ("python -m vlash.bench.methods_report", "vlash.bench.methods_report", "MethodsReportConfig"),
    ("python -m vlash.bench.ship", "vlash.bench.ship", "ShipConfig"),
    ("python -m vlash.bench.doc_tables", "vlash.bench.doc_tables.__main__", "DocTablesConfig"),
    ("python -m vlash.report", "vlash.report", "ReportConfig"),
    ("python -m vlash.evaluate.calibration", "vlash.evaluate.calibration", "CalibrationConfig"),
    ("python -m vlash.evaluate.speed", "vlash.evaluate.speed", "SpeedConfig"),
    ("python -m vlash.sim.delay_sweep", "vlash.sim.delay_sweep", "DelaySweepConfig"),
    ("python -m vlash.sim.demos", "vlash.sim.demos", "DemosConfig"),
    (
        "python -m vlash.sim.manip.encoder_pretrain",
        "vlash.sim.manip.encoder_pretrain",
        "EncoderPretrainConfig",
    ),
    ("python -m vlash.sim.manip.smolvla_base", "vlash.sim.manip.smolvla_base", "SmolvlaBaseConfig"),
]


def _config(module: str, name: str) -> type:
    return getattr(importlib.import_module(module), name)


def test_no_command_parses_outside_the_one_grammar():
    """No argparse anywhere in the package, and draccus's parser only inside cli_args."""
    bad = []
    for path in SRC.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            if any(n.split(".")[0] == "argparse" for n in names):
                bad.append(f"{path.relative_to(SRC)}: imports argparse")
            if path.name != "cli_args.py" and any(
                n.startswith("draccus.argparsing") for n in names
            ):
                bad.append(f"{path.relative_to(SRC)}: draccus's ArgumentParser")
            if (
                path.name != "cli_args.py"
                and isinstance(node, ast.Attribute)
                and node.attr == "parse"
                and isinstance(node.value, ast.Name)
                and node.value.id == "draccus"
            ):
                bad.append(f"{path.relative_to(SRC)}:{node.lineno}: draccus.parse")
    assert not bad, "\n".join(bad)


def test_every_command_config_is_parsed_by_cli_args():
    """Each config class of COMMANDS is the first argument of a cli_args parse call somewhere
    (so a command added without its config listed here is caught by the next test)."""
    parsed: set[str] = set()
    for path in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and node.args:
                fn = node.func
                name = fn.id if isinstance(fn, ast.Name) else getattr(fn, "attr", "")
                first = node.args[0]
                cls = first.id if isinstance(first, ast.Name) else getattr(first, "attr", None)
                if name in ("parse", "parse_args", "_parse") and cls and cls.endswith("Config"):
                    parsed.add(cls)
    listed = {c for _, _, c in COMMANDS}
    assert listed - parsed == set(), "listed but never parsed"
    hidden = {"ServeProcConfig", "OpenpiServeProcConfig", "MethodsMergeConfig"}
    assert parsed - listed - hidden == set(), "parsed by a command this test does not list"


@pytest.mark.parametrize("command,module,name", COMMANDS, ids=[c for c, _, _ in COMMANDS])
def test_every_option_has_a_help_text(command, module, name):
    cls = _config(module, name)
    missing = []
    for f in dataclasses.fields(cls):
        doc = docstring.get_attribute_docstring(cls, f.name)
        computed = (f.metadata.get("custom_args") or {}).get("help")
        if not (doc.comment_above or doc.comment_inline or doc.docstring_below or computed):
            missing.append(f.name)
    assert not missing, f"{command}: options without help: {missing}"


def _help(argv: list[str]) -> str:
    from vlash.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    return out.getvalue()


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "delays", "--help"],
        ["bench", "manipulation", "--help"],
        ["eval", "--help"],
        ["eval", "--env.type=pusht", "--help"],
        ["run", "--help"],
        ["serve", "--help"],
        ["bench", "engine", "--help"],
    ],
    ids=" ".join,
)
def test_help_exits_0_and_lists_every_option(argv):
    text = _help(argv)
    command = "vlash " + " ".join(a for a in argv if a != "--help")
    module, name = next((m, n) for c, m, n in COMMANDS if c == command)
    for f in dataclasses.fields(_config(module, name)):
        assert f"--{f.name}" in text, f"{command} --help lacks --{f.name}"


def test_sweep_helps_list_every_valid_method():
    from vlash.bench import delays, manipulation
    from vlash.evaluate import gym_eval, lerobot_env

    text = " ".join(_help(["bench", "delays", "--help"]).split())
    assert all(m in text for m in delays.SWEEP_METHODS)
    assert "a2c2" in text and "vlash_a2c2" in text
    text = " ".join(_help(["bench", "manipulation", "--help"]).split())
    assert all(m in text for m in manipulation.METHODS)
    text = " ".join(_help(["eval", "--help"]).split())
    assert all(m in text for m in gym_eval.EVAL_METHODS) and "--env.type" in text
    text = " ".join(_help(["eval", "--env.type=pusht", "--help"]).split())
    assert "--env.type" in text and all(m in text for m in lerobot_env._methods_here())
