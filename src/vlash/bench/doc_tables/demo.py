"""`vlash demo` on the shipped goalie checkpoints (docs/getting-started.md), from
`vlash demo --json docs/results/demo.json --out_dir outputs/demo_docs`."""

from __future__ import annotations

import math
from typing import Any

from vlash.bench.doc_tables import Table, md_row


def demo(payload: dict[str, Any]) -> str:
    """One row per mode, then the set-up the rows were measured under."""
    c = payload["config"]
    out = [
        md_row(
            [
                "mode",
                "success",
                "stall ticks",
                "latency ms",
                "Δ ticks",
                "reaction ms",
                "boundary jump",
                "in-chunk step",
            ]
        ),
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in payload["results"]:
        reaction = r["reaction_ms_mean"]
        out.append(
            md_row(
                [
                    r["mode"],
                    f"{r['success']:.3f}",
                    str(r["stall_ticks"]),
                    f"{r['latency_ms_mean']:.1f}",
                    f"{r['delay_ticks_mean']:.1f}",
                    "-" if reaction is None else f"{reaction:.0f}",
                    f"{r['boundary_discontinuity']:.3f}",
                    f"{r['within_chunk_step']:.3f}",
                ]
            )
        )
    n = c["num_envs"]
    half_width = 100 * 1.96 * math.sqrt(0.25 / n)  # the widest 95% interval, at p = 0.5
    clock = (
        f"wall clock, inference padded to >= {c['inference_ms']:g} ms in a {c['worker']} worker"
        if c["clock"] == "wall"
        else f"sim clock, Δ = {c['sim_delay']}"
    )
    kicks = "/".join(str(e) for e in c["events"])
    out += [
        "",
        f"{n} {c['task']} envs per mode, {clock}, kicks at ticks {kicks}, "
        f"K = {c['execution_horizon']}, seed {c['seed']}. With {n} envs a success rate is "
        f"within ±{half_width:.0f} points (95%).",
    ]
    return "\n".join(out)


TABLES = (Table("demo", ("demo.json",), demo),)
