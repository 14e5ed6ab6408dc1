"""Reaction latency measured against the paper's and the tick-aware formulas (`vlash bench
reaction`, docs/benchmarks/reaction.md)."""

from __future__ import annotations

from typing import Any

from vlash.bench import reaction as _bench
from vlash.bench.doc_tables import Table, md_header, md_row
from vlash.report import fmt

NAMES = {"sync": "Sync", "naive": "Naive", "vlash": "**VLASH**", "rtc": "RTC"}
STAGES = tuple(_bench.STAGE_COLUMNS[1:])  # every stage column but "run"


def _within(r: dict[str, Any]) -> str:
    got = [
        name
        for key, name in (
            ("within_one_period", "paper formula"),
            ("within_one_period_ticks", "tick formula"),
        )
        if r.get(key)
    ]
    return " and ".join(got) if got else "neither"


def headline(payload: dict[str, Any]) -> str:
    """The paper's setting: each mode at its latency (RTC at its own), max and mean reaction
    against the continuous formula (D + 2L / 2L) and the tick one (D + 2ΔP / 2ΔP)."""
    head = [
        "mode",
        "L ms",
        "Δ ticks",
        "events",
        "max ms",
        "mean ms",
        "paper formula max D+2L / 2L",
        "tick formula max D+2ΔP / 2ΔP",
        "tick formula mean",
        "max within one period of",
    ]
    out = md_header(head)
    for mode, r in payload["modes"].items():
        full = payload["by_latency"][f"{r['latency_ms']:g}"][mode]
        name = NAMES.get(mode, mode)
        best = mode == "vlash"
        mx = f"{r['max_reaction_ms']:.1f}"
        out.append(
            md_row(
                [
                    name,
                    f"{r['latency_ms']:g}",
                    str(full["formula_delay_ticks"]),
                    str(r["events"]),
                    f"**{mx}**" if best else mx,
                    f"{r['mean_reaction_ms']:.1f}",
                    f"{r['formula_max_ms']:.1f}",
                    f"{r['formula_max_ms_ticks']:.0f}",
                    f"{r['formula_mean_ms_ticks']:.0f}",
                    _within(r),
                ]
            )
        )
    c, t = payload["config"], payload["targets"].get("vlash_over_sync")
    out += [
        "",
        f"{payload['fps']:g} Hz, Sync K = {c['execution_horizon']} "
        f"(D = {payload['execution_duration_ms']:g} ms), {c['seconds']:g} s and {c['events']} "
        f"events per run, {c['worker']} worker; {payload['machine']['cpu_count']} CPUs, load "
        "average at the end "
        + " / ".join(f"{x:.1f}" for x in payload["machine"]["loadavg"])
        + " (1 / 5 / 15 min).",
    ]
    if t:
        out.append(
            f"Sync / VLASH max reaction: {t['measured']:.2f}x measured, {t['formula_ticks']:.2f}x "
            f"from the tick formula, {t['formula']:.2f}x from the paper's formula."
        )
    return "\n".join(out) + "\n"


def stages(payload: dict[str, Any]) -> str:
    """p50 / p99 ms of each stage of every run (capture -> first executed action)."""
    present = [(k, h) for k, h in STAGES if any(k in st for st in payload["stages"].values())]
    head = ["run", *(h for _, h in present)]
    out = md_header(head)
    for run, st in payload["stages"].items():
        cells = [
            f"{st[k]['p50_ms']:.2f} / {st[k]['p99_ms']:.2f}" if k in st else "-" for k, _ in present
        ]
        out.append(md_row([f"`{run}`", *cells]))
    out += [
        "",
        "p50 / p99 ms. `padding`: the sleep that pads the scripted policy to L; `inference`: the "
        "policy's own call.",
    ]
    return "\n".join(out) + "\n"


def runs(payload: dict[str, Any]) -> str:
    """Every run (each latency, and the small VLA at its own), in the bench's own columns
    (`vlash.bench.reaction.COLUMNS`); Δ ticks: each delay seen x its count."""
    out = md_header([h for _, h in _bench.COLUMNS])
    for by_mode in [*payload["by_latency"].values(), payload["tiny_model"]]:
        for r in by_mode.values():
            r = r | {"delay": ", ".join(f"{k}x{v}" for k, v in r["delay_ticks"].items())}
            out.append(md_row([fmt(r.get(k), 1) for k, _ in _bench.COLUMNS]))
    out += [
        "",
        "excluded: events during which the control loop itself stalled for more than two "
        "periods; at max Δ: the tick formula at the largest Δ of the run.",
    ]
    return "\n".join(out) + "\n"


TABLES = (
    Table("reaction", ("bench_reaction.json",), headline),
    Table("reaction_runs", ("bench_reaction.json",), runs),
    Table("reaction_stages", ("bench_reaction.json",), stages),
)
