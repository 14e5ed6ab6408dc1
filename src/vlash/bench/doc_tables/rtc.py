"""Exact RTC vs Sync vs LeRobot's RTC on tiny LeRobot flow policies (`vlash bench rtc`,
docs/benchmarks/rtc.md)."""

from __future__ import annotations

from typing import Any

from vlash.bench.doc_tables import Table, md_header, md_row

NAMES = {"pi0": "pi0", "pi05": "pi0.5", "smolvla": "SmolVLA"}


def cost(payload: dict[str, Any]) -> str:
    """p50 latency per model and method (x Sync), exact soft over LeRobot's, and each method's
    mean |frozen prefix - previous chunk|."""
    c, env = payload["config"], payload["environment"]
    head = [
        "model",
        "Sync ms",
        "exact RTC soft (x Sync)",
        "exact RTC hard",
        "LeRobot's RTC",
        "exact soft / LeRobot",
        "prefix error Sync / soft / hard / LeRobot",
    ]
    out = md_header(head)
    for kind, m in payload["models"].items():
        lat, x, err = m["latency"], m["over_sync_p50"], m["prefix_abs_err"]

        def cell(method: str, lat: dict = lat, x: dict = x) -> str:
            return f"{lat[method]['p50_ms']:.1f} ({x[method]:.2f}x)"

        out.append(
            md_row(
                [
                    NAMES.get(kind, kind),
                    f"{lat['sync']['p50_ms']:.1f}",
                    cell("exact_soft"),
                    cell("exact_hard"),
                    cell("lerobot"),
                    f"{m['exact_over_lerobot_p50']:.2f}x",
                    " / ".join(
                        f"{err[k]:.2f}" for k in ("sync", "exact_soft", "exact_hard", "lerobot")
                    ),
                ]
            )
        )
    steps = sorted({m["num_steps"] for m in payload["models"].values()})
    out += [
        "",
        f"{env['device']}, {env['threads']} torch threads; d = {c['delay']}, "
        f"s = {c['execution_horizon']}, β = {c['beta']:g}, "
        f"{'/'.join(map(str, steps))} flow steps; p50 of {c['calls']} calls after "
        f"{c['warmup']} warm-up. Prefix error: mean |a_i - previous chunk_i| over the frozen "
        f"prefix (i < d), normalized action space.",
    ]
    return "\n".join(out) + "\n"


TABLES = (Table("rtc_cost", ("bench_rtc_tiny_cpu.json",), cost),)
