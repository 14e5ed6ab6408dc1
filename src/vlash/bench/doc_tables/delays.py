"""Success vs delay on the dynamic tasks (`vlash bench delays`, docs/benchmarks/delays.md).

The sweep JSONs are `vlash.bench.delays` payloads (rows looked up with the sweep's own
`vlash.sim.sweep_report.lookup`: a method whose mode is sync runs at Δ = 0 with the same K);
the expert ceilings are `vlash.sim.delay_sweep` payloads (keys sync<K>, naive<Δ>, state<Δ>,
vlash<Δ>, and with --simulator vsim<Δ> and the roll-forward errors rf_*<Δ>). The helpers
here are shared with `vlash.bench.doc_tables.v2`.
"""

from __future__ import annotations

from typing import Any

from vlash.bench.doc_tables import Table, md
from vlash.sim.sweep_report import lookup

# ---------------------------------------------------------------- shared helpers


def _is_sync(payload: dict[str, Any], method: str) -> bool:
    return payload["methods"][method]["mode"] == "sync"


def row(
    payload: dict[str, Any], method: str, delay: int, k: int | None = None, task: str = "mean"
) -> dict[str, Any] | None:
    """The row of (task, method, Δ, K) in a sweep, K = max(Δ, 1) unless given."""
    return lookup(
        payload["results"],
        task,
        method,
        delay,
        max(delay, 1) if k is None else k,
        sync=_is_sync(payload, method),
    )


def cell(r: dict[str, Any] | None, ci: bool = True) -> str:
    if r is None:
        return "-"
    return f"{r['success_rate']:.3f} ±{r['ci95']:.3f}" if ci else f"{r['success_rate']:.3f}"


def methods_of(payload: dict[str, Any]) -> list[str]:
    return list(payload["config"]["methods"])


def caption(payload: dict[str, Any]) -> str:
    cfg = payload["config"]
    tasks = cfg["tasks"]
    setting = ""
    if cfg.get("disturbance") is not None:
        setting += f", disturbance {cfg['disturbance']:g}"
    noise = {k: v for k, v in (cfg.get("action_noise") or {}).items() if v}
    if noise:
        setting += ", action noise " + ", ".join(f"{k}={v:g}" for k, v in noise.items())
    return (
        f"Mean over {len(tasks)} tasks ({', '.join(tasks)}), {cfg['n']:,} rollouts per task and "
        f"point{setting}; success ± 95 % CI; K = max(Δ, 1); sync runs at Δ = 0 with the same K "
        "(the upper bound)."
    )


def method_table(payload: dict[str, Any], jump: bool = False, ci: bool = True) -> str:
    """One row per method, one column per Δ of the delay panel (task mean); `jump`: the
    mean boundary jump (action step at chunk switches) at the largest Δ."""
    delays = list(payload["config"]["delays"])
    dmax = max(delays)
    header = ["method", *(f"Δ={d}" for d in delays)]
    if jump:
        header.append(f"jump Δ={dmax}")
    body = []
    for m in methods_of(payload):
        cells = [m, *(cell(row(payload, m, d), ci) for d in delays)]
        if jump:
            r = row(payload, m, dmax)
            j = None if r is None else r.get("boundary_jump")
            cells.append("-" if j is None else f"{j:.3f}")
        body.append(cells)
    return md(header, body)


def points(x: float, sign: bool = True) -> str:
    return f"{100 * x:+.1f}" if sign else f"{100 * x:.1f}"


# ---------------------------------------------------------------- delays.md tables


def _ceiling_rows(payload: dict[str, Any]) -> list[list[str]]:
    mean = next(r for r in payload["results"] if r["task"] == "mean")
    dist = payload["config"]["disturbance"]
    out = []
    for d in range(1, 5):
        if f"naive{d}" not in mean:
            continue
        out.append(
            [
                f"{dist:g}",
                str(d),
                *(
                    f"{mean[key]:.3f}"
                    for key in (f"sync{max(d, 1)}", f"naive{d}", f"state{d}", f"vlash{d}")
                ),
            ]
        )
    return out


def expert_ceilings(*payloads: dict[str, Any]) -> str:
    """The scripted experts' success per disturbance level and Δ (mean over tasks)."""
    cfg = payloads[0]["config"]
    body = [r for p in payloads for r in _ceiling_rows(p)]
    head = (
        f"Scripted experts, {cfg['num_envs']:,} envs, {cfg['kinds'][0]} actions, mean over "
        f"{len(cfg['tasks'])} tasks; K = max(Δ, 1)."
    )
    table = md(["disturbance", "Δ", "sync (K)", "naive", "state", "vlash (expert ceiling)"], body)
    return f"{head}\n\n{table}"


def _minutes(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m} min {s} s"


def _throughput(payload: dict[str, Any], note_bid: bool = False) -> str:
    t = payload["throughput"]
    line = f"{t['points']} points in {_minutes(t['wall_s'])} wall"
    if t.get("cpu_s") is not None:
        line += f" ({_minutes(t['cpu_s'])} of CPU)"
    line += (
        f"; {t['env_steps_per_s']:,.0f} env steps/s, {t['policy_calls_per_s']:.2f} batched "
        f"policy calls/s = {t['policy_queries_per_s']:,.0f} per-env queries/s"
    )
    rows = [r for r in payload["results"] if r["task"] != "mean" and r.get("wall_s") is not None]
    if note_bid and any(r["method"] == "bid" for r in rows):
        share = sum(r["wall_s"] for r in rows if r["method"] == "bid") / sum(
            r["wall_s"] for r in rows
        )
        line += f"; BID's points took {100 * share:.0f} % of the points' time"
    return line + "."


def _budget(payload: dict[str, Any]) -> str:
    """The training budget of the checkpoints the sweep recorded (plain: the `naive` key,
    offsets: the `vlash` key of `config.checkpoints`)."""
    ck = payload["config"]["checkpoints"]
    parts = []
    for label, key in (("plain", "naive"), ("offsets", "vlash")):
        runs = [v for k, v in ck.items() if k.endswith(f"/{key}")]
        if not runs:
            continue
        steps = "/".join(f"{s:,}" for s in sorted({v["steps"] for v in runs}))
        walls = [v["wall_s"] for v in runs]
        parts.append(f"{label} {steps} steps ({min(walls):.0f}-{max(walls):.0f} s each)")
    first = next(iter(ck.values()))
    extra = f", batch {first['batch_size']}"
    if first.get("episodes"):
        extra += f", {first['episodes']:,} expert episodes per task"
    return "Checkpoints: " + ", ".join(parts) + extra + "."


def full_sweep(payload: dict[str, Any]) -> str:
    """The delay panel of the full sweep, its cost and its checkpoints' budget."""
    return "\n\n".join(
        [caption(payload), method_table(payload), _throughput(payload, True), _budget(payload)]
    )


def horizon_panel(payload: dict[str, Any]) -> str:
    cfg = payload["config"]
    d = cfg["horizon_delay"]
    ks = list(cfg["horizons"])
    body, widest = [], 0.0
    for m in methods_of(payload):
        rs = [row(payload, m, d, k) for k in ks]
        widest = max([widest, *(r["ci95"] for r in rs if r is not None)])
        body.append([m, *(cell(r, ci=False) for r in rs)])
    head = (
        f"Execution horizon panel: Δ = {d} (sync at Δ = 0 with the same K), mean over tasks; "
        f"95 % CI half-widths at most {widest:.3f}."
    )
    return f"{head}\n\n" + md(["method", *(f"K={k}" for k in ks)], body)


def per_task(payload: dict[str, Any]) -> str:
    """Every task at the largest Δ (K = Δ)."""
    d = max(payload["config"]["delays"])
    ms = methods_of(payload)
    body = [
        [t, *(cell(row(payload, m, d, task=t), ci=False) for m in ms)]
        for t in payload["config"]["tasks"]
    ]
    return f"Per task at Δ = {d} (K = {max(d, 1)}):\n\n" + md(["task", *ms], body)


def targets(payload: dict[str, Any]) -> str:
    """The issue's targets (the sweep's own `targets`) with the numbers behind each."""
    t = payload["targets"]
    delays = sorted(payload["config"]["delays"])
    dmax = max(delays)
    ms = methods_of(payload)

    def p(m: str, d: int) -> float:
        r = row(payload, m, d)
        assert r is not None, (m, d)
        return float(r["success_rate"])

    def verdict(key: str) -> str:
        return "met" if t[key] else "**missed**"

    body = []
    v, n = p("vlash", dmax), p("naive", dmax)
    measured = f"vlash − naive {points(v - n)} points ({v:.3f} vs {n:.3f})"
    if "vlash_no_offsets" in ms:
        measured += f"; vlash_no_offsets {points(p('vlash_no_offsets', dmax) - n)}"
    body.append(
        [
            f"VLASH ≥ Naive + 25 points at Δ={dmax}",
            measured,
            verdict("target_vlash_ge_naive_plus_0.25"),
        ]
    )
    small = [d for d in delays if d <= 2]

    def gaps(m: str) -> str:
        return " / ".join(points(p("sync", d) - p(m, d), sign=False) for d in small)

    at = " / ".join(map(str, small))
    measured = f"sync − vlash {gaps('vlash')} points at Δ = {at}"
    if "vlash_no_offsets" in ms:
        measured += f"; sync − vlash_no_offsets {gaps('vlash_no_offsets')}"
    body.append(
        [
            "VLASH within 5 points of Sync for Δ ≤ 2",
            measured,
            verdict("target_vlash_within_0.05_of_sync"),
        ]
    )
    parts = []
    for m in ("rtc", "bid"):
        if m in ms:
            diffs = " / ".join(points(p(m, d) - p("naive", d)) for d in delays)
            parts.append(f"{m} − naive {diffs} points")
    body.append(
        [
            "RTC between Naive and VLASH",
            "; ".join(parts) + f" at Δ = {' / '.join(map(str, delays))}",
            verdict("target_rtc_between"),
        ]
    )
    return "Targets (mean over tasks):\n\n" + md(["target", "measured", "verdict"], body)


def _quick(payload: dict[str, Any]) -> str:
    return "\n\n".join([caption(payload), method_table(payload), _throughput(payload)])


def _dist1(payload: dict[str, Any]) -> str:
    return "\n\n".join([caption(payload), method_table(payload), targets(payload)])


def offsets_16k(follow: dict[str, Any], full: dict[str, Any]) -> str:
    """VLASH with the offsets checkpoints trained twice as long, against the full sweep's
    VLASH and its ablation (same seeds) on the same tasks."""
    delays = list(follow["config"]["delays"])
    body = []
    for t in follow["config"]["tasks"]:
        for label, p, m in (
            (
                f"vlash, {full['config']['checkpoints'][f'{t}/vlash']['steps']:,} steps",
                full,
                "vlash",
            ),
            (
                f"vlash, {follow['config']['checkpoints'][f'{t}/vlash']['steps']:,} steps",
                follow,
                "vlash",
            ),
            ("vlash_no_offsets", full, "vlash_no_offsets"),
        ):
            body.append([t, label, *(cell(row(p, m, d, task=t), ci=False) for d in delays)])
    head = f"{follow['config']['n']:,} rollouts per point, K = max(Δ, 1):"
    return f"{head}\n\n" + md(["task", "method", *(f"Δ={d}" for d in delays)], body)


def no_disturbance(*payloads: dict[str, Any]) -> str:
    """Checkpoints retrained and swept at disturbance 0, every task of the given sweeps."""
    delays = list(payloads[0]["config"]["delays"])
    body = []
    for p in payloads:
        for t in p["config"]["tasks"]:
            for m in methods_of(p):
                body.append([t, m, *(cell(row(p, m, d, task=t), ci=False) for d in delays)])
    cfg = payloads[0]["config"]
    head = (
        f"Disturbance {cfg['disturbance']:g}, {cfg['n']:,} rollouts per point, K = max(Δ, 1) "
        "(sync at Δ = 0):"
    )
    return f"{head}\n\n" + md(["task", "method", *(f"Δ={d}" for d in delays)], body)


TABLES = (
    Table(
        "delays_expert_ceilings",
        ("expert_delays_dist1.json", "expert_delays_dist0.25.json"),
        expert_ceilings,
    ),
    Table("delays_full", ("bench_delays.json",), full_sweep),
    Table("delays_full_horizon", ("bench_delays.json",), horizon_panel),
    Table("delays_full_per_task", ("bench_delays.json",), per_task),
    Table("delays_full_targets", ("bench_delays.json",), targets),
    Table(
        "delays_offsets_16k",
        ("followup_offsets_16k_steps.json", "bench_delays.json"),
        offsets_16k,
    ),
    Table(
        "delays_no_disturbance",
        ("followup_dist0_balance_reach.json", "followup_dist0_goalie.json"),
        no_disturbance,
    ),
    Table("delays_dist1", ("bench_delays_n1024_delay2_4_dist1.json",), _dist1),
    Table("delays_quick", ("bench_delays_quick.json",), _quick),
)
