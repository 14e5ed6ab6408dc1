"""The headline results: one row per benchmark, for the README and the benchmarks overview.
Every figure is read from its benchmark's JSON; the targets and the paper's figures are the
issue's and the paper's words, labelled as such."""

from __future__ import annotations

from typing import Any

from vlash.bench.doc_tables import Table

SOURCES = (
    "bench_methods.json",
    "bench_delays.json",
    "bench_finetune.json",
    "bench_reaction.json",
    "bench_engine.json",
    "bench_serve.json",
)


def _study(payload: dict[str, Any], delay: int) -> dict[str, float]:
    """Task-mean success at `delay` of the dynamics suite's H = 8, fixed-latency, delta-action
    sweep on symbolic observations (sync: Δ = 0, same K)."""
    out = {}
    want = ("mean", 8, "fixed", "delta", "dynamics", "symbolic")
    for r in payload["results"]:
        axes = ("task", "chunk", "latency_model", "action_kind", "suite", "observation")
        if tuple(r.get(a) for a in axes) != want:
            continue
        sync = payload["methods"][r["method"]]["mode"] == "sync"
        if r["horizon"] == delay and r["delay"] == (0 if sync else delay):
            out[r["method"]] = 100 * r["success_rate"]
    return out


def _delays_mean(payload: dict[str, Any], delay: int) -> dict[str, float]:
    """Mean over the tasks at `delay` with K = max(Δ, 1) (sync: Δ = 0, same K)."""
    tasks = payload["config"]["tasks"]
    acc: dict[str, list[float]] = {}
    for r in payload["results"]:
        sync = r["method"] == "sync"
        if (
            r["task"] in tasks
            and r["horizon"] == max(delay, 1)
            and r["delay"] == (0 if sync else delay)
        ):
            acc.setdefault(r["method"], []).append(r["success_rate"])
    return {m: 100 * sum(v) / len(v) for m, v in acc.items() if len(v) == len(tasks)}


def _render(prefix: str):
    def render(methods, delays, finetune, reaction, engine, serve) -> str:
        st = _study(methods, 4)
        dl = _delays_mean(delays, 4)
        rx = reaction["modes"]
        cam = serve["by_camera"]["224x224"]
        rows = [
            (
                "every method on equal terms (dynamics suite, H = 8, Δ = 4, 3 training seeds)",
                f"VLASH + A2C2 {st['vlash_a2c2']:.1f} %, A2C2 {st['a2c2']:.1f} %, VLASH's "
                f"roll-forward on the plain policy {st['vlash_no_offsets']:.1f} %, naive "
                f"{st['naive']:.1f} %, RTC {st['rtc']:.1f} % (sync, open loop for K = 4: "
                f"{st['sync']:.1f} %)",
                "the best combination ≥ every single method at every Δ ≥ 2",
                "methods.md",
            ),
            (
                "success vs delay (5 kinematic tasks, Δ = 4)",
                f"VLASH {dl['vlash']:.1f} % vs naive {dl['naive']:.1f} % "
                f"(+{dl['vlash'] - dl['naive']:.1f} points; sync {dl['sync']:.1f} %)",
                "≥ +25 points (paper, Kinetix: +30.5)",
                "delays.md",
            ),
            (
                "fine-tuning step, shared observation vs standard (Δmax = 3, same batch)",
                f"{finetune['speedup_by_dmax']['3']:.2f}x faster",
                "≥ 3.2x (paper 3.26x)",
                "engine.md",
            ),
            (
                "max reaction to an event, 50 Hz, H100 latencies (measured on the wall clock)",
                f"sync {rx['sync']['max_reaction_ms']:.0f} ms, VLASH "
                f"{rx['vlash']['max_reaction_ms']:.0f} ms "
                f"({reaction['speedup_max_vs_sync']['vlash']:.2f}x)",
                f"paper's formula {reaction['paper']['H100']['speedup_vs_sync']:.1f}x",
                "reaction.md",
            ),
            (
                "VLASH's inference-call overhead over sync; control jitter p99 (tuned)",
                f"{engine['vlash_overhead_ratio']:.4f}x; "
                f"{engine['jitter_p99_ms']['process']:.3f} ms",
                "≤ 1.01x; ≤ 2 ms",
                "engine.md",
            ),
            (
                "remote inference overhead per request, 224x224 camera, p50",
                f"vlash {cam['vlash']['overhead_p50_ms']:.1f} ms, LeRobot's gRPC "
                f"{cam['lerobot']['overhead_p50_ms']:.1f} ms",
                "≤ 5 ms and ≤ 0.5x LeRobot's",
                "../remote.md",
            ),
        ]
        out = ["| benchmark | measured | target | details |", "|---|---|---|---|"]
        for what, got, target, page in rows:
            out.append(f"| {what} | {got} | {target} | [page]({prefix}{page}) |")
        return "\n".join(out) + "\n"

    return render


TABLES = (
    Table("headline_readme", SOURCES, _render("docs/benchmarks/")),
    Table("headline", SOURCES, _render("")),
)
