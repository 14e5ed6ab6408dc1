"""Markdown tables of a `vlash bench delays` sweep JSON (e.g. docs/results/bench_methods.json):
one table per axis combination (suite, action kind, observation, chunk size H, latency model)
with the task mean of every method at every Δ, pooled over the training seeds, and the
budgets behind it. `merge` joins the sweeps of one study run per chunk size into one file.

    python -m vlash.bench.methods_report docs/results/bench_methods.json
    python -m vlash.bench.methods_report merge H8.json H16.json --out docs/results/bench_methods.json

docs/benchmarks/methods.md shows this output (the `methods_study` table of
`vlash.bench.doc_tables`); a test regenerates it from the JSON and fails when they differ.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vlash.cli_args import parse, usage_error

STUDY_D_MAX = {8: 4, 16: 8, 32: 12}
"""chunk size H -> the study's d_max (vlash.bench.delays.STUDY, kept here so rendering a
JSON needs no torch; a test pins the two equal)."""

AXES = ("suite", "action_kind", "observation", "chunk", "latency_model")


def _fmt(r: dict[str, Any] | None, best: float) -> str:
    if r is None:
        return "-"
    cell = f"{100 * r['success_rate']:.1f} ±{100 * r['ci95']:.1f}"
    return f"**{cell}**" if r["success_rate"] >= best - 1e-12 else cell


def _at(rows: list[dict[str, Any]], method: str, d: int, sync: bool) -> dict[str, Any] | None:
    """The row of `method` in the column Δ = d (K = max(d, 1); sync: measured at Δ = 0)."""
    return next(
        (
            r
            for r in rows
            if r["method"] == method
            and r["delay"] == (0 if sync else d)
            and r["horizon"] == max(d, 1)
        ),
        None,
    )


def study_d_max(r: dict[str, Any]) -> int | None:
    """The d_max a row's checkpoint was trained with: its own record, else (rows written
    before it was recorded) the study's for the chunk size (plain: 0)."""
    if r.get("d_max") is not None:
        return int(r["d_max"])
    if r.get("checkpoint") == "plain":
        return 0
    return STUDY_D_MAX.get(r.get("chunk"))  # type: ignore[arg-type]


def _at_study_d_max(r: dict[str, Any]) -> bool:
    """The row belongs to the main tables: a plain checkpoint, or one trained at its chunk
    size's study d_max (rows of the d_max sweep have their own table)."""
    own = STUDY_D_MAX.get(r.get("chunk"))  # type: ignore[arg-type]
    return own is None or study_d_max(r) in (0, None, own)


def tables(payload: dict[str, Any]) -> str:
    """The report as markdown (deterministic: a function of the JSON only)."""
    rows = [r for r in payload["results"] if r["task"] == "mean" and _at_study_d_max(r)]
    methods = list(payload["config"]["methods"])
    out: list[str] = []
    combos = sorted(
        {tuple(r.get(a) for a in AXES) for r in rows},
        key=lambda c: tuple(x if isinstance(x, int) else str(x) for x in c),
    )
    for combo in combos:
        where = dict(zip(AXES, combo, strict=True))
        sel = [r for r in rows if all(r.get(a) == v for a, v in where.items())]
        delays = sorted(
            {r["delay"] for r in sel if payload["methods"][r["method"]]["mode"] != "sync"}
        )

        def at(m: str, d: int, sel: list[dict] = sel) -> dict | None:
            return _at(sel, m, d, payload["methods"][m]["mode"] == "sync")

        any_row = sel[0]
        seeds = any_row.get("training_seeds")
        per_task = [
            r["task"]
            for r in payload["results"]
            if r["task"] != "mean" and all(r.get(a) == v for a, v in where.items())
        ]
        tasks = list(dict.fromkeys(per_task)) or payload["config"]["tasks"]
        out.append(
            f"**{where['suite']} suite, {where['action_kind']} actions, {where['observation']} "
            f"observations, H = {where['chunk']}, latency {where['latency_model']}** — task mean over "
            f"{', '.join(tasks)}; training seeds {seeds}; success % ± 95 % CI over seeds × "
            f"rollouts; K = max(Δ, 1); sync runs at Δ = 0 (the upper bound)"
        )
        out.append("")
        out.append("| method | " + " | ".join(f"Δ={d}" for d in delays) + " |")
        out.append("|---|" + "---|" * len(delays))
        best = {
            d: max(
                (r["success_rate"] for m in methods if m != "sync" and (r := at(m, d))), default=1.0
            )
            for d in delays
        }
        for m in methods:
            if all(at(m, d) is None for d in delays):
                continue
            cells = [_fmt(at(m, d), best[d] if m != "sync" else 2.0) for d in delays]
            out.append(f"| {m} | " + " | ".join(cells) + " |")
        out.append("")
    sweep = d_max_table(payload)
    if sweep:
        out.append(sweep)
        out.append("")
    budget = _budgets(payload)
    if budget:
        out.append(budget)
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def per_task_table(
    payload: dict[str, Any], where: dict[str, Any], methods: list[str] | None = None
) -> str:
    """One row per (task, method) of the rows matching `where` (axis -> value), success %
    ± 95 % CI per Δ: what a task mean hides (e.g. absolute targets, where one task can lose
    what the other gains)."""
    rows = [
        r
        for r in payload["results"]
        if r["task"] != "mean"
        and _at_study_d_max(r)
        and all(r.get(a) == v for a, v in where.items())
    ]
    if not rows:
        return ""
    names = methods or list(payload["config"]["methods"])
    delays = sorted({r["delay"] for r in rows if payload["methods"][r["method"]]["mode"] != "sync"})
    out = ["| task | method | " + " | ".join(f"Δ={d}" for d in delays) + " |"]
    out.append("|---|---|" + "---|" * len(delays))
    for task in dict.fromkeys(r["task"] for r in rows):
        of_task = [r for r in rows if r["task"] == task]
        for m in names:
            sync = payload["methods"][m]["mode"] == "sync"
            hits = {d: _at(of_task, m, d, sync) for d in delays}
            if any(hits.values()):
                out.append(
                    f"| {task} | {m} | " + " | ".join(_fmt(hits[d], 2.0) for d in delays) + " |"
                )
    return "\n".join(out)


def absolute_tasks(payload: dict[str, Any]) -> str:
    """The absolute-action study per task (docs/benchmarks/methods.md)."""
    where = {"action_kind": "absolute", "chunk": 8, "latency_model": "fixed"}
    body = per_task_table(payload, where)
    return (
        "Dynamics suite, absolute targets, H = 8, fixed latency, per task; success % ± 95 % "
        "CI over 3 training seeds × 256 rollouts; K = max(Δ, 1); sync at Δ = 0.\n\n" + body
    )


def d_max_table(payload: dict[str, Any]) -> str:
    """Per chunk size with more than one trained d_max: each method on trained checkpoints
    (offsets, rtc_train) at each d_max, per task (a task mean over other tasks at another
    d_max would not compare), for the tasks and methods measured at two d_max or more."""
    rows = [
        r
        for r in payload["results"]
        if r["task"] != "mean"
        and r.get("latency_model") == "fixed"
        and r.get("checkpoint") not in (None, "plain")
    ]
    out = []
    for chunk in sorted({r["chunk"] for r in rows}):
        sel = [r for r in rows if r["chunk"] == chunk]
        levels: dict[tuple[str, str], set[int]] = {}
        for r in sel:
            d = study_d_max(r)
            if d is not None:
                levels.setdefault((r["task"], r["method"]), set()).add(d)
        swept = {k: v for k, v in levels.items() if len(v) >= 2}
        if not swept:
            continue
        delays = sorted({r["delay"] for r in sel})
        out.append(
            f"**d_max sweep, H = {chunk}** ({sel[0]['suite']} suite, {sel[0]['action_kind']} "
            "actions, fixed latency): the same method on checkpoints trained with offsets / "
            "training-time RTC prefixes up to d_max, the same steps; success % ± 95 % CI over "
            "seeds × rollouts"
        )
        out.append("")
        out.append("| task | method | d_max | " + " | ".join(f"Δ={d}" for d in delays) + " |")
        out.append("|---|---|---|" + "---|" * len(delays))
        for (task, m), lv in sorted(swept.items()):
            for level in sorted(lv):
                of = [r for r in sel if r["task"] == task and study_d_max(r) == level]
                cells = [_fmt(_at(of, m, d, sync=False), 2.0) for d in delays]
                out.append(f"| {task} | {m} | {level} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out).rstrip()


def _budgets(payload: dict[str, Any]) -> str:
    """One line: the steps of every checkpoint variant and head, the rollouts per point."""
    rows = [r for r in payload["results"] if r["task"] != "mean"]
    steps: dict[str, set] = {}
    heads: set = set()
    for r in rows:
        steps.setdefault(r["checkpoint"], set()).add(str(r.get("train_steps")))
        if r.get("corrector_steps") is not None:
            heads.add(str(r["corrector_steps"]))
    if not steps:
        return ""
    parts = [f"{v} {'/'.join(sorted(s))} steps" for v, s in sorted(steps.items())]
    n = sorted({r["n"] for r in rows})
    cost = payload.get("corrector_ms_p50")
    line = "Budgets: checkpoints " + ", ".join(parts)
    if heads:
        line += f"; A2C2 heads {'/'.join(sorted(heads))} steps on top of their base"
    line += f"; {'/'.join(map(str, n))} rollouts per point (all seeds)"
    if cost is not None:
        line += (
            f"; A2C2 head per tick at batch 1: p50 {cost:.3f} ms, "
            f"p99 {payload['corrector_ms_p99']:.3f} ms"
        )
    return line + "."


def merge(payloads: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """One study file from the sweeps of one run per chunk size: the rows concatenated (a
    point present in two inputs is a ValueError), methods and delays united, every input's
    config kept under `runs`, the corrector cost of the first input that measured one."""
    seen: set[tuple] = set()
    results: list[dict] = []
    for pl in payloads:
        for r in pl["results"]:
            key = tuple(str(r.get(a)) for a in (*AXES, "task", "method", "delay", "horizon"))
            key += (str(study_d_max(r)),)
            if key in seen:
                raise ValueError(f"point {key} is in two inputs")
            seen.add(key)
            results.append(r)
    methods: dict[str, Any] = {}
    for pl in payloads:
        methods.update(pl["methods"])
    first = payloads[0]
    config = dict(first["config"])
    config["methods"] = list(dict.fromkeys(m for pl in payloads for m in pl["config"]["methods"]))
    config["delays"] = sorted({d for pl in payloads for d in pl["config"]["delays"]})
    out: dict[str, Any] = {
        k: v for k, v in first.items() if k not in ("results", "config", "methods")
    }
    timed = next((pl for pl in payloads if pl.get("corrector_ms_p50") is not None), first)
    for k in ("corrector_ms_p50", "corrector_ms_p99", "corrector_cost"):
        if k in timed:
            out[k] = timed[k]
    out.update(
        config=config,
        methods=methods,
        # an input that is itself a merge contributes its own runs
        runs=[
            run
            for n, pl in zip(names, payloads, strict=True)
            for run in pl.get("runs") or [{"file": n, "config": pl["config"]}]
        ],
        results=results,
    )
    return out


@dataclass(frozen=True)
class MethodsReportConfig:
    """Markdown tables of a `vlash bench delays` sweep JSON."""

    json: str  # a vlash bench delays JSON


@dataclass(frozen=True)
class MethodsMergeConfig:
    """One study file from the sweeps of one run per chunk size."""

    inputs: tuple[str, ...]  # vlash bench delays JSONs
    out: str  # the merged study JSON


def main(argv: list[str] | None = None) -> int:
    import sys

    argv = sys.argv[1:] if argv is None else argv
    prog = "python -m vlash.bench.methods_report"
    if argv[:1] == ["merge"]:
        m = parse(MethodsMergeConfig, argv[1:], prog=f"{prog} merge", positional=("inputs",))
        if not m.inputs:
            raise usage_error(f"{prog} merge", "name at least one vlash bench delays JSON")
        payloads = [json.loads(Path(f).read_text()) for f in m.inputs]
        try:
            merged = merge(payloads, [Path(f).name for f in m.inputs])
        except ValueError as e:
            raise usage_error(f"{prog} merge", str(e)) from None
        Path(m.out).write_text(json.dumps(merged, indent=1, allow_nan=False) + "\n")
        print(f"{len(merged['results'])} rows -> {m.out}")
        return 0
    args = parse(MethodsReportConfig, argv, prog=prog, positional=("json",))
    print(tables(json.loads(Path(args.json).read_text())), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
