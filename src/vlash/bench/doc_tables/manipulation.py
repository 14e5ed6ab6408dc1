"""The manipulation suite (`vlash bench manipulation`, docs/benchmarks/manipulation.md): the
sweeps of the small VLA, LeRobot's SmolVLA and the scripted planner, their targets, the
training-seed spread and SmolVLA's from-scratch negative result."""

from __future__ import annotations

import math
import re
from pathlib import PurePath
from typing import Any

from vlash.bench.doc_tables import Table
from vlash.bench.manipulation import METHODS, REFERENCE_FLOOR, TASKS

Row = dict[str, Any]


def _pct(x: float, digits: int) -> str:
    return f"{100 * x:.{digits}f}"


def _secs(x: float) -> str:
    return "–" if x is None or math.isnan(x) else f"{x:.2f}"


def _find(rows: list[Row], **where: Any) -> Row | None:
    return next((r for r in rows if all(r.get(k) == v for k, v in where.items())), None)


def _sets(payload: dict[str, Any]) -> list[str]:
    """The checkpoint sets' names (seed0, seed1, ...), in `per_set` order."""
    return [PurePath(c).name for c in payload["checkpoints"]]


def _cell(r: Row | None, digits: int, completion: bool = True) -> str:
    """success % (each checkpoint set's, when several) / completion s."""
    if r is None:
        return "–"
    out = _pct(r["success_rate"], digits)
    per_set = r.get("per_set") or []
    if len(per_set) > 1:
        out += " (" + "/".join(_pct(x, 0) for x in per_set) + ")"
    return f"{out} / {_secs(r['completion_s'])}" if completion else out


def _order(rows: list[Row]) -> list[tuple[str, int]]:
    """(method, Δ) of the rows, methods in the suite's order."""
    present = {(r["method"], r["delay"]) for r in rows}
    return sorted(present, key=lambda md: (list(METHODS).index(md[0]), md[1]))


def _n(rows: list[Row]) -> str:
    return "/".join(str(n) for n in sorted({r["n"] for r in rows}))


def grid(rows: list[Row], digits: int) -> str:
    """method x Δ rows, one column per q: success % / completion s."""
    qs = sorted({r["q"] for r in rows})
    out = ["| method | Δ | " + " | ".join(f"q={q:g}" for q in qs) + " |"]
    out.append("|---|---|" + "---|" * len(qs))
    for method, delay in _order(rows):
        cells = [_cell(_find(rows, method=method, delay=delay, q=q), digits) for q in qs]
        out.append(f"| {method} | {delay} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def task_grid(payload: dict[str, Any], q: float = 1.0) -> str:
    """At one q: method x Δ rows, one column per task and the mean over the tasks (only where
    every task ran the point)."""
    rows = [r for r in payload["results"] if r["q"] == q]
    tasks = sorted({r["task"] for r in rows}, key=TASKS.index)
    means = [r for r in payload["task_means"] if r["q"] == q]
    head = "| method | Δ | " + " | ".join(tasks) + " | mean |"
    out = [head, "|---|---|" + "---|" * (len(tasks) + 1)]
    for method, delay in _order(rows):
        cells = [
            _cell(_find(rows, task=t, method=method, delay=delay), 1, completion=False)
            for t in tasks
        ]
        m = _find(means, method=method, delay=delay)
        cells.append(_pct(m["success_rate"], 1) if m and m["tasks"] == len(tasks) else "–")
        out.append(f"| {method} | {delay} | " + " | ".join(cells) + " |")
    per_task = ", ".join(f"{t} n = {_n([r for r in rows if r['task'] == t])}" for t in tasks)
    sets = _sets(payload)
    note = f" (pooled, then {'/'.join(sets)})" if len(sets) > 1 else ""
    return f"q = {q:g}, success %{note} per task; {per_task} episodes a point.\n\n" + "\n".join(out)


def pick_place(payload: dict[str, Any], digits: int = 0) -> str:
    rows = [r for r in payload["results"] if r["task"] == "pick_place"]
    sets = _sets(payload)
    note = f" (pooled, then {'/'.join(sets)})" if len(sets) > 1 else ""
    return (
        f"pick_place, {_n(rows)} episodes a point, success %{note} / completion s "
        f"(mean over the successful episodes; – where none succeeded or the point cannot "
        f"run).\n\n" + grid(rows, digits)
    )


def planner(payload: dict[str, Any]) -> str:
    means = [r for r in payload["task_means"] if r["policy"] == "planner"]
    tasks = sorted({r["task"] for r in payload["results"]}, key=TASKS.index)
    per_task = _n(payload["results"])
    return (
        f"Mean over {', '.join(tasks)} ({per_task} episodes a task and point), success % / "
        f"completion s.\n\n" + grid(means, 1)
    )


def _verdict(t: Row) -> str:
    if t["met"] is True:
        return "met"
    if t["met"] is False:
        return "**missed**"
    floor = f"{_pct(REFERENCE_FLOOR, 0)} % floor"
    if "comparisons" in t:
        return f"n/a (no point reaches the {floor})" if t["comparisons"] else "n/a (none ran)"
    return f"n/a (sync below the {floor})"


def targets(payload: dict[str, Any]) -> str:
    """The targets `vlash bench manipulation` computes, with the numbers each compares."""
    out = ["| target | measured | verdict |", "|---|---|---|"]
    for t in payload["targets"]:
        if "comparisons" in t:
            got = (
                f"above {t['above']}, equal {t['equal']}, below {t['below']} "
                f"of {t['comparisons']} comparisons"
            )
            if t.get("not_run"):
                got += f"; {len(t['not_run'])} not run"
        else:
            got = (
                f"vlash {_pct(t['vlash'], 1)} % vs sync {_pct(t['sync'], 1)} % "
                f"(gap {t['gap_points']:.1f} points)"
            )
            if "completion_ratio" in t:
                got += f", completion {t['completion_ratio']:.3f}×"
        out.append(f"| {t['target']} | {got} | {_verdict(t)} |")
    return "\n".join(out)


_SPREAD_LABEL = re.compile(r"offsets state_from=(\w+), seed (\d+)")
_SET_SEED = re.compile(r"seed(\d+)$")


def seed_spread(sweep: dict[str, Any], spread: dict[str, Any]) -> str:
    """pick_place at Δ = 0, q = 1 (where vlash runs exactly like sync) per training seed: the
    shipped sets from the pooled sweep's `per_set`, the extra checkpoints from the spread runs."""
    where = {"task": "pick_place", "delay": 0, "q": 1.0}
    seeds = [int(m.group(1)) for c in sweep["checkpoints"] if (m := _SET_SEED.search(c))]
    cells: dict[tuple[str, int], list[float]] = {}
    ns: set[int] = set()
    labels = {"sync": "plain (sync)", "vlash": "offsets, `state_from: action` (vlash)"}
    for method, label in labels.items():
        r = _find(sweep["results"], method=method, **where)
        if r is None:
            continue
        ns.add(r["n"] // len(r["per_set"]))
        for seed, x in zip(seeds, r["per_set"], strict=True):
            cells.setdefault((label, seed), []).append(x)
    for r in spread["results"]:
        m = _SPREAD_LABEL.match(r["checkpoint"])
        if m is None or r["method"] != "vlash" or _find([r], **where) is None:
            continue
        ns.add(r["n"])
        cells.setdefault(
            (f"offsets, `state_from: {m.group(1)}` (vlash)", int(m.group(2))), []
        ).append(r["success_rate"])
    rows = list(dict.fromkeys(label for label, _ in cells))
    cols = sorted({seed for _, seed in cells})
    out = [
        "| checkpoint | " + " | ".join(f"seed {s}" for s in cols) + " | mean | max − min |",
        "|---|" + "---|" * (len(cols) + 2),
    ]
    for label in rows:
        firsts = [cells[(label, s)][0] for s in cols if (label, s) in cells]
        row = [" / ".join(_pct(x, 1) for x in cells.get((label, s), [])) or "–" for s in cols]
        row.append(_pct(sum(firsts) / len(firsts), 1))
        row.append(_pct(max(firsts) - min(firsts), 1) if len(firsts) > 1 else "–")
        out.append(f"| {label} | " + " | ".join(row) + " |")
    n = "/".join(map(str, sorted(ns)))
    return (
        f"pick_place at Δ=0, q=1, success %, n = {n} episodes a cell. A checkpoint run in both "
        f"files shows the sweep's value, then the spread run's; mean and max − min take the "
        f"first.\n\n" + "\n".join(out)
    )


_SHIPPED = re.compile(r"= shipped (\w+)")


def rerun(sweep: dict[str, Any], spread: dict[str, Any]) -> str:
    """The same shipped checkpoint at the same points in two sweeps (the policy's sampling
    noise differs with what ran before it): the pooled sweep's `per_set` entry, the rerun."""
    sets = _sets(sweep)
    pairs: dict[tuple[str, int], dict[float, str]] = {}
    name = ""
    for r in spread["results"]:
        m = _SHIPPED.search(r["checkpoint"])
        if m is None or m.group(1) not in sets:
            continue
        name = m.group(1)
        s = _find(sweep["results"], task=r["task"], method=r["method"], delay=r["delay"], q=r["q"])
        if s is None:
            continue
        first = s["per_set"][sets.index(name)]
        pairs.setdefault((r["method"], r["delay"]), {})[r["q"]] = (
            f"{_pct(first, 1)} / {_pct(r['success_rate'], 1)}"
        )
    qs = sorted({q for v in pairs.values() for q in v})
    out = ["| method | Δ | " + " | ".join(f"q={q:g}" for q in qs) + " |"]
    out.append("|---|---|" + "---|" * len(qs))
    for method, delay in sorted(pairs, key=lambda md: (list(METHODS).index(md[0]), md[1])):
        cells = [pairs[(method, delay)].get(q, "–") for q in qs]
        out.append(f"| {method} | {delay} | " + " | ".join(cells) + " |")
    return (
        f"pick_place, the {name} offsets checkpoint, success %: its entry in the pooled sweep "
        f"/ the seed-spread run of the same checkpoint.\n\n" + "\n".join(out)
    )


def smolvla_scratch(payload: dict[str, Any]) -> str:
    """Closed-loop success of the from-scratch checkpoints, the camera-blind floor, and the
    offline chunk errors."""
    out = ["| checkpoint (pick_place, sync Δ=0 q=1) | success |", "|---|---|"]
    for run in payload["runs"]:
        for r in run["results"]:
            wins = round(r["success_rate"] * r["n"])
            out.append(
                f"| {run['checkpoint']} | {wins}/{r['n']} ({_pct(r['success_rate'], 1)} %) |"
            )
    floor = {k: v for k, v in payload["random_chunks_floor"].items() if k != "note"}
    out += [
        "",
        f"Random chunks ({payload['random_chunks_floor']['note']}):",
        "",
        "| " + " | ".join(floor) + " |",
        "|" + "---|" * len(floor),
        "| " + " | ".join(f"{_pct(v, 1)} %" for v in floor.values()) + " |",
    ]
    err = {k: v for k, v in payload["offline_chunk_error_rad"].items() if k != "note"}
    out += [
        "",
        f"Offline chunk error, rad ({payload['offline_chunk_error_rad']['note']}):",
        "",
        "| | rad |",
        "|---|---|",
        *(f"| `{k}` | {v:.3f} |" for k, v in err.items()),
    ]
    return "\n".join(out)


SMALL = "bench_manipulation_small_vla.json"
SMOL = "bench_manipulation_smolvla.json"
PLANNER = "bench_manipulation_planner.json"
SPREAD = "manip_seed_spread.json"

TABLES = (
    Table("manip_small_vla_pick_place", (SMALL,), pick_place),
    Table("manip_small_vla_tasks", (SMALL,), task_grid),
    Table("manip_small_vla_targets", (SMALL,), targets),
    Table("manip_seed_spread", (SMALL, SPREAD), seed_spread),
    Table("manip_seed1_rerun", (SMALL, SPREAD), rerun),
    Table("manip_smolvla_pick_place", (SMOL,), lambda p: pick_place(p, digits=1)),
    Table("manip_smolvla_tasks", (SMOL,), task_grid),
    Table("manip_smolvla_targets", (SMOL,), targets),
    Table("manip_smolvla_scratch", ("manip_smolvla_scratch.json",), smolvla_scratch),
    Table("manip_planner", (PLANNER,), planner),
    Table("manip_planner_targets", (PLANNER,), targets),
)
