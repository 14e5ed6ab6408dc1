"""Engine overhead and jitter (`vlash bench engine`) and fine-tuning step time (`vlash bench
finetune`), docs/benchmarks/engine.md."""

from __future__ import annotations

from typing import Any

from vlash.bench.doc_tables import Table, md_header, md_row

# not measurements: the shared-observation target at Δmax = 3 (the block-sparse attention's
# token-count limit, `vlash.bench.finetune`) and the paper's figure on 4x H100
FINETUNE_TARGET, FINETUNE_PAPER = 3.2, 3.26


def _met(ok: bool) -> str:
    return "met" if ok else "**not met**"


def metrics(payload: dict[str, Any]) -> str:
    """The headline metrics against their targets, then every jitter run."""
    o, t, met = payload["overhead"], payload["targets"], payload["met"]
    runs = payload["jitter_runs"]
    tuned = {r["worker"]: r for r in runs if r["tuned"]}
    default = {r["worker"]: r for r in runs if not r["tuned"]}
    cmd = "`vlash bench engine --json docs/results/bench_engine.json`"
    out = [md_row(["metric", "target", "measured", "command"]), "|---|---|---|---|"]
    out.append(
        md_row(
            [
                "`vlash_overhead_ratio`",
                f"<= {t['vlash_overhead_ratio']:g}",
                f"**{payload['vlash_overhead_ratio']:.4f}** ({_met(met['vlash_overhead_ratio'])}; "
                f"median of {o['repeats']} paired vlash / sync calls; per call sync "
                f"{o['sync_call_ms']:.2f} ms, vlash {o['vlash_call_ms']:.2f} ms, conditioning "
                f"{o['sync_prepare_us']:.0f} µs vs {o['vlash_prepare_us']:.0f} µs, medians)",
                cmd,
            ]
        )
    )
    p = tuned["process"]
    out.append(
        md_row(
            [
                f"`jitter_p99_ms`, process worker, {p['setup']}",
                f"<= {t['jitter_p99_ms_process']:g}",
                f"**{p['jitter_p99_ms']:.3f}** ({_met(met['jitter_p99_ms_process'])}; "
                f"p50 {p['jitter_p50_ms']:.3f})",
                "same",
            ]
        )
    )
    if "thread" in tuned:
        r = tuned["thread"]
        out.append(
            md_row(
                [
                    f"`jitter_p99_ms`, thread worker, {r['setup']}",
                    "",
                    f"{r['jitter_p99_ms']:.3f} (p50 {r['jitter_p50_ms']:.3f})",
                    "same",
                ]
            )
        )
    if default:
        workers = [w for w in ("process", "thread") if w in default]
        setups = sorted({default[w]["setup"] for w in workers})
        out.append(
            md_row(
                [
                    f"`jitter_p99_ms`, {' / '.join(workers)}, default set-up ({', '.join(setups)})",
                    "",
                    " / ".join(f"{default[w]['jitter_p99_ms']:.2f}" for w in workers),
                    "same",
                ]
            )
        )
    head = [
        "worker",
        "control loop",
        "inference ms (mean)",
        "inferences",
        "ticks",
        "jitter p50 ms",
        "jitter p99 ms",
        "overruns",
        "stall ticks",
    ]
    out += ["", *md_header(head)]
    for r in runs:
        out.append(
            md_row(
                [
                    r["worker"],
                    r["setup"],
                    f"{r['compute_ms_mean']:.1f}",
                    str(r["inferences"]),
                    str(r["ticks"]),
                    f"{r['jitter_p50_ms']:.3f}",
                    f"{r['jitter_p99_ms']:.3f}",
                    str(r["overruns"]),
                    str(r["stall_ticks"]),
                ]
            )
        )
    m, pol = payload["machine"], payload["policy"]
    threads = f" on {pol['threads']} torch thread(s)" if "threads" in pol else ""
    out += [
        "",
        f"{m['cpu_count']} CPUs, {m['processor']}, GPU: {m.get('cuda') or 'none'}; torch "
        f"{m.get('torch', '?')}, Python {m['python']}. {payload['fps']:g} Hz; the policy: "
        f"{pol['layers']} matmul layers x {pol['tokens']} tokens x {pol['width']} wide, "
        f"calibrated to {pol['target_ms']:g} ms per call{threads}.",
    ]
    return "\n".join(out) + "\n"


def finetune(payload: dict[str, Any]) -> str:
    """Time per optimizer step, standard vs shared observation, per Δmax."""
    c, model = payload["config"], payload["model"]
    head = [
        "Δmax",
        "effective batch",
        "standard ms",
        "shared ms",
        "speedup",
        "speedup (medians)",
        "speedup (CPU time)",
    ]
    out = md_header(head)
    for r in payload["rows"]:
        cells = [
            str(r["max_offset"]),
            str(r["effective_batch"]),
            f"{r['standard_ms']:.0f}",
            f"{r['shared_ms']:.0f}",
            f"{r['speedup']:.2f}x",
            f"{r['speedup_median']:.2f}x",
            f"{r['speedup_cpu_time']:.2f}x",
        ]
        if r["max_offset"] == c["max_offset"]:
            cells = [f"**{x}**" for x in cells]
        out.append(md_row(cells))
    b = c["per_device_batch"]
    out += [
        "",
        f"Best of {c['repeats']} steps after {c['warmup']} warm-up (`speedup (medians)`: the "
        f"ratio of the medians); standard: batch {b} x (Δmax + 1), one offset each; shared: "
        f"batch {b}, Δmax + 1 branches each. Model: {model['prefix_tokens']} observation tokens, "
        f"{model['branch_tokens']} state+action tokens per branch, width {c['width']}, depth "
        f"{c['depth']}, {model['parameters'] / 1e6:.1f} M parameters, {c['attention']} "
        f"attention, torch threads: {payload['device']['threads']} on {payload['device']['kind']}. "
        "Load average at the end "
        + " / ".join(f"{x:.1f}" for x in payload["load_average"])
        + f" (1 / 5 / 15 min). At Δmax = {c['max_offset']}: {payload['speedup']:.2f}x "
        f"(target, not measured: >= {FINETUNE_TARGET:g}x; the paper's figure: "
        f"{FINETUNE_PAPER:g}x on 4x H100).",
    ]
    return "\n".join(out) + "\n"


TABLES = (
    Table("engine", ("bench_engine.json",), metrics),
    Table("finetune", ("bench_finetune.json",), finetune),
)
