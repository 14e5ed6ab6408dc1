"""The report of a success-vs-delay sweep, shared by `vlash bench delays` (the project's tasks)
and `vlash eval` (any gymnasium env): result rows, task means, the two-panel plot and tables.

A result row is a dict with at least task, method, delay, horizon, success_rate, ci95, n;
`vlash bench delays` rows also carry the axes (`AXES`: suite, action_kind, observation),
which task means keep apart, and the rollouts' boundary_jump / jerk_rms (`METRICS`), which
they average. Panels: "delay" (Δ with K = max(Δ, 1)) and "horizon" (K at a fixed Δ). A
method in `sync` always runs at Δ = 0 (the upper bound) and is looked up there. `where`
(a dict of field -> value) restricts lookups, plots and tables to one axis combination.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vlash.report import table

STYLES = {
    "sync": ("k", "--"),
    "naive": ("tab:red", "-"),
    "rtc": ("tab:orange", "-"),
    "bid": ("tab:purple", "-"),
    "vlash": ("tab:blue", "-"),
    "vlash_no_offsets": ("tab:cyan", ":"),
    "rtc_hard": ("tab:brown", "-."),
    "vlash_simulator": ("tab:green", "-."),
    "rtc_train": ("tab:olive", "-"),
    "a2c2": ("tab:pink", "-"),
    "vlash_a2c2": ("navy", "-"),
    "rtc_train_a2c2": ("darkgreen", "--"),
    "vlash_fitted": ("tab:gray", "-"),
    "vlash_fitted_no_offsets": ("tab:gray", ":"),
    "vlash_simulator_no_offsets": ("tab:green", ":"),
    "vlash_rtc_train": ("slateblue", "-"),
}
AXES = ("suite", "action_kind", "observation", "chunk", "latency_model")
"""Row fields that name an axis combination: task means never mix them."""
METRICS = ("boundary_jump", "within_chunk_step", "jerk_rms")
"""Per-row rollout metrics that task means average (when every row has them)."""


def ci95(p: float, n: int) -> float:
    """Half-width of the normal-approximation 95% interval of a success rate."""
    return 1.96 * math.sqrt(max(p * (1 - p), 0.0) / n) if n else float("nan")


_CARRIED = (
    "variant",
    "checkpoint",
    "s",
    "disturbance",
    "action_noise",
    "training_seeds",
    "train_steps",
    "corrector_steps",
    "d_max",
)
"""Fields equal across a mean's tasks (same method and point) that the mean row keeps."""


_SUMMED = ("wall_s", "cpu_s", "env_steps", "policy_calls", "train_wall_s", "corrector_train_wall_s")
_PER_SET = ("training_seed", "checkpoint_id", "train_steps", "corrector_steps")


def pool_seeds(rows: list[dict]) -> list[dict]:
    """Rows of the same point from several checkpoint sets (one per training seed, same env
    seeds) as one row each: success over every rollout, `per_seed` each set's rate, and a
    95 % interval over seeds x rollouts: 1.96 x the larger of the standard error across the
    seeds' rates (which holds both the seed and the rollout spread) and the pooled binomial
    one (a floor when the seeds happen to agree). `train_steps` stays a number only when
    every seed's checkpoint had the same steps (else the list, visibly unequal)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = tuple(r.get(a) for a in AXES) + (r["task"], r["method"], r["delay"], r["horizon"])
        groups.setdefault(key, []).append(r)
    out = []
    for rs in groups.values():
        rs = sorted(rs, key=lambda r: r.get("checkpoint_set", 0))
        n = sum(r["n"] for r in rs)
        rates = [r["success_rate"] for r in rs]
        p = sum(r["success_rate"] * r["n"] for r in rs) / n
        k = len(rs)
        between = float(np.std(rates, ddof=1) / math.sqrt(k)) if k > 1 else 0.0
        row = {key: v for key, v in rs[0].items() if key not in ("checkpoint_set",)}
        row.update(
            {
                "success_rate": p,
                "ci95": 1.96 * max(between, math.sqrt(max(p * (1 - p), 0.0) / n)),
                "n": n,
                "n_seeds": k,
                "per_seed": rates,
                "training_seeds": [r.get("training_seed") for r in rs],
            }
        )
        for f in _PER_SET[1:]:
            vals = [r.get(f) for r in rs]
            row[f] = vals[0] if f != "checkpoint_id" and len(set(map(str, vals))) == 1 else vals
        for f in _SUMMED:
            vals = [r[f] for r in rs if r.get(f) is not None]
            row[f] = sum(vals) if vals else None
        for f in (*METRICS, "corrector_ms_p50", "corrector_ms_p99"):
            present = [float(r[f]) for r in rs if r.get(f) is not None]
            row[f] = float(np.mean(present)) if present else None
        row.pop("training_seed", None)
        out.append(row)
    return out


def task_means(results: list[dict]) -> list[dict]:
    """Per (axes, method, Δ, K): the success rate averaged over tasks, CI from the per-task
    ones; `METRICS` averaged too."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        key = tuple(r.get(a) for a in AXES) + (r["method"], r["delay"], r["horizon"])
        groups.setdefault(key, []).append(r)
    out = []
    for key, rs in groups.items():
        name, d, k = key[len(AXES) :]
        p = float(np.mean([r["success_rate"] for r in rs]))
        var = sum((r["ci95"] / 1.96) ** 2 for r in rs) / len(rs) ** 2
        row: dict[str, Any] = {"task": "mean", "method": name}
        row.update({a: v for a, v in zip(AXES, key, strict=False) if v is not None})
        row.update(
            {f: rs[0][f] for f in _CARRIED if f in rs[0] and all(r.get(f) == rs[0][f] for r in rs)}
        )
        row.update(
            {
                "delay": d,
                "horizon": k,
                "success_rate": p,
                "ci95": 1.96 * math.sqrt(var),
                "n": sum(r["n"] for r in rs),
                "num_tasks": len(rs),
            }
        )
        for f in METRICS:
            vals = [r.get(f) for r in rs]
            if f in rs[0] and all(v is None or isinstance(v, int | float) for v in vals):
                finite = [float(v) for v in vals if v is not None and not math.isnan(v)]
                row[f] = float(np.mean(finite)) if finite else None
        out.append(row)
    return out


def _matches(r: Mapping[str, Any], where: Mapping[str, Any] | None) -> bool:
    return where is None or all(r.get(f) == v for f, v in where.items())


def lookup(
    results: list[dict],
    task: str,
    name: str,
    delay: int,
    k: int,
    *,
    sync: bool = False,
    where: Mapping[str, Any] | None = None,
) -> dict | None:
    d = 0 if sync else delay
    for r in results:
        if (r["task"], r["method"], r["delay"], r["horizon"]) == (task, name, d, k) and _matches(
            r, where
        ):
            return r
    return None


def plot(
    results: list[dict],
    path: Path,
    tasks: list[str],
    methods: list[str],
    *,
    delays: Sequence[int],
    horizon_delay: int,
    max_horizon: int,
    title: str,
    sync: Collection[str] = ("sync",),
    where: Mapping[str, Any] | None = None,
) -> Path:
    """Two rows (success vs Δ, success vs K at `horizon_delay`), one column per task + mean;
    `where`: the rows of one axis combination."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = tasks + ["mean"]
    fig, axes = plt.subplots(2, len(cols), figsize=(3.1 * len(cols), 6.4), squeeze=False)
    for j, task in enumerate(cols):
        for row, xs in enumerate(
            [
                [(d, max(d, 1)) for d in delays],
                [(horizon_delay, k) for k in range(1, max_horizon + 1)],
            ]
        ):
            ax = axes[row][j]
            for name in methods:
                found = [
                    (
                        d if row == 0 else k,
                        lookup(results, task, name, d, k, sync=name in sync, where=where),
                    )
                    for d, k in xs
                ]
                pts = [(x, r) for x, r in found if r is not None]
                if not pts:
                    continue
                x = [a for a, _ in pts]
                y = np.array([r["success_rate"] for _, r in pts])
                e = np.array([r["ci95"] for _, r in pts])
                success_curve(ax, name, x, y, e)
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(task)
                ax.set_xlabel("inference delay Δ (K = max(Δ,1))")
            else:
                ax.set_xlabel(f"execution horizon K (Δ = {horizon_delay})")
            if j == 0:
                ax.set_ylabel("success rate")
    return save_success_figure(fig, axes, title, path)


def success_curve(ax: Any, name: str, x: Any, y: np.ndarray, e: np.ndarray) -> None:
    """One method's success curve with its 95% band, in the method's style (`STYLES`)."""
    color, ls = STYLES.get(name, (None, "-"))
    ax.plot(x, y, ls, color=color, marker="o", ms=3, label=name)
    ax.fill_between(x, y - e, y + e, color=color, alpha=0.15)


def save_success_figure(fig: Any, axes: Any, title: str, path: Path) -> Path:
    """Legend on the first panel, the title, and the PNG written to `path` (dirs made)."""
    import matplotlib.pyplot as plt

    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def panel_tables(
    results: list[dict],
    methods: list[str],
    *,
    delays: Sequence[int],
    horizon_delay: int,
    max_horizon: int,
    task: str = "mean",
    sync: Collection[str] = ("sync",),
    where: Mapping[str, Any] | None = None,
) -> list[tuple[str, str]]:
    """(panel name, plain-text table of success per method) for both panels."""
    out = []
    for panel, rows in (
        ("delay", [(d, max(d, 1)) for d in delays]),
        (f"horizon (Δ={horizon_delay})", [(horizon_delay, k) for k in range(1, max_horizon + 1)]),
    ):
        table_rows = []
        for d, k in rows:
            row: dict[str, Any] = {"Δ": d, "K": k}
            for name in methods:
                r = lookup(results, task, name, d, k, sync=name in sync, where=where)
                row[name] = None if r is None else r["success_rate"]
            if any(row[name] is not None for name in methods):
                table_rows.append(row)
        out.append((panel, table(table_rows, [("Δ", "Δ"), ("K", "K")] + [(m, m) for m in methods])))
    return out


def metric_table(
    results: list[dict],
    methods: list[str],
    *,
    delays: Sequence[int],
    metric: str = "boundary_jump",
    task: str = "mean",
    sync: Collection[str] = ("sync",),
    where: Mapping[str, Any] | None = None,
) -> str:
    """Plain-text table of a rollout metric (`METRICS`) per method on the delay panel."""
    rows = []
    for d in delays:
        row: dict[str, Any] = {"Δ": d, "K": max(d, 1)}
        for name in methods:
            r = lookup(results, task, name, d, max(d, 1), sync=name in sync, where=where)
            row[name] = None if r is None else r.get(metric)
        if any(row[name] is not None for name in methods):
            rows.append(row)
    return table(rows, [("Δ", "Δ"), ("K", "K")] + [(m, m) for m in methods])


def s_sweep_table(
    results: list[dict],
    name: str,
    *,
    delays: Sequence[int],
    max_horizon: int,
    task: str = "mean",
    where: Mapping[str, Any] | None = None,
) -> str | None:
    """Success of `name` per Δ (rows) and execution horizon s (columns), with the best s
    per Δ; None when the sweep has no point of it beyond the panels."""
    ss = list(range(1, max_horizon + 1))
    rows = []
    for d in delays:
        row: dict[str, Any] = {"Δ": d}
        best = None
        for s in ss:
            r = lookup(results, task, name, d, s, where=where)
            row[f"s={s}"] = None if r is None else r["success_rate"]
            if r is not None and (best is None or r["success_rate"] > best[1]):
                best = (s, r["success_rate"])
        row["best s"] = None if best is None else best[0]
        rows.append(row)
    cols = [c for c in (f"s={s}" for s in ss) if sum(r[c] is not None for r in rows) > 0]
    if sum(r[c] is not None for r in rows for c in cols) <= len(rows):
        return None
    return table(rows, [("Δ", "Δ")] + [(c, c) for c in cols] + [("best s", "best s")])
