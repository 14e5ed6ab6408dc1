"""Markdown tables of a `vlash bench delays` sweep JSON (e.g. docs/results/bench_methods.json):
one table per axis combination (suite, action kind, observation, latency model) with the task
mean of every method at every Δ, pooled over the training seeds, and the budgets behind it.

    python -m vlash.bench.methods_report docs/results/bench_methods.json

The README's results table is this output between its `<!-- bench_methods -->` markers; a
test regenerates it from the JSON and fails when they differ.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

BEGIN, END = "<!-- bench_methods:begin -->", "<!-- bench_methods:end -->"
AXES = ("suite", "action_kind", "observation", "latency_model")


def _fmt(r: dict[str, Any] | None, best: float) -> str:
    if r is None:
        return "-"
    cell = f"{100 * r['success_rate']:.1f} ±{100 * r['ci95']:.1f}"
    return f"**{cell}**" if r["success_rate"] >= best - 1e-12 else cell


def tables(payload: dict[str, Any]) -> str:
    """The report as markdown (deterministic: a function of the JSON only)."""
    rows = [r for r in payload["results"] if r["task"] == "mean"]
    methods = list(payload["config"]["methods"])
    delays = payload["config"]["delays"]
    out: list[str] = []
    combos = sorted({tuple(r.get(a) for a in AXES) for r in rows}, key=lambda c: tuple(map(str, c)))
    for combo in combos:
        where = dict(zip(AXES, combo, strict=True))
        sel = [r for r in rows if all(r.get(a) == v for a, v in where.items())]

        def at(m: str, d: int, sel: list[dict] = sel) -> dict | None:
            sync = payload["methods"][m]["mode"] == "sync"
            hits = [
                r
                for r in sel
                if r["method"] == m
                and r["delay"] == (0 if sync else d)
                and r["horizon"] == max(d, 1)
            ]
            return hits[0] if hits else None

        any_row = sel[0]
        seeds = any_row.get("training_seeds")
        tasks = payload["config"]["tasks"]
        out.append(
            f"**{where['suite']} suite, {where['action_kind']} actions, {where['observation']} "
            f"observations, latency {where['latency_model']}** — task mean over "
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
    budget = _budgets(payload)
    if budget:
        out.append(budget)
        out.append("")
    return "\n".join(out).rstrip() + "\n"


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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m vlash.bench.methods_report", description=__doc__.splitlines()[0]
    )
    p.add_argument("json", help="a vlash bench delays JSON")
    args = p.parse_args(argv)
    print(tables(json.loads(Path(args.json).read_text())), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
