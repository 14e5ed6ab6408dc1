"""Benchmark v2 (`vlash bench delays` with its axes, docs/benchmarks/v2.md): the experts'
ceilings per suite and action kind (`vlash.sim.delay_sweep --simulator`), the sweeps per
suite / action kind / observation, PI's s sweep, and the roll-forward error of
`vlash.bench.rollforward_error`."""

from __future__ import annotations

from typing import Any

from vlash.bench.doc_tables import Table, md
from vlash.bench.doc_tables.delays import caption, method_table, methods_of, row


def _short(v: float) -> str:
    s = f"{v:.3f}"
    return s[1:] if s.startswith("0.") else s


def expert_ceilings(*payloads: dict[str, Any]) -> str:
    """Per suite and action kind, each expert's success at Δ = 1/2/3/4 (mean over tasks) and
    how wrong each roll-forward was (rms error / rms motion of the joint positions)."""
    cols = [("sync", "sync"), ("naive", "naive"), ("state", "state"), ("vlash", "vlash (analytic)")]
    cols.append(("vsim", "vsim"))
    body = []
    for p in payloads:
        for mean in (r for r in p["results"] if r["task"] == "mean"):
            delays = sorted(int(k[5:]) for k in mean if k.startswith("naive"))
            cells = [f"{mean['suite']} {mean['kind']}"]
            for key, _ in cols:
                ks = [max(d, 1) for d in delays] if key == "sync" else delays
                cells.append("/".join(_short(mean[f"{key}{k}"]) for k in ks))
            for key in ("rf_vlash", "rf_vsim"):
                cells.append("/".join(f"{mean[f'{key}{d}']:.2f}" for d in delays))
            body.append(cells)
    cfg = payloads[0]["config"]
    head = (
        f"Scripted experts, {cfg['num_envs']} envs, disturbance {cfg['disturbance']:g}, action "
        f"noise {cfg['action_noise']:g}, mean over {len(cfg['tasks'])} tasks, at Δ = 1/2/3/4 "
        "(K = max(Δ, 1)); `rf` = roll-forward error, rms error over rms motion of the joint "
        "positions (0 exact, 1 as wrong as not rolling forward)."
    )
    header = ["suite / kind", *(h for _, h in cols), "rf analytic", "rf vsim"]
    return f"{head}\n\n" + md(header, body)


def sweep(payload: dict[str, Any]) -> str:
    return f"{caption(payload)}\n\n{method_table(payload, jump=True)}"


def sweep_no_jump(payload: dict[str, Any]) -> str:
    return f"{caption(payload)}\n\n{method_table(payload)}"


def s_sweep(payload: dict[str, Any]) -> str:
    """PI's sweep: success / boundary jump of each method at every execution horizon s."""
    cfg = payload["config"]
    out = []
    for d in cfg["delays"]:
        ss = sorted(
            {
                r["horizon"]
                for r in payload["results"]
                if r["task"] == "mean" and r["delay"] == d and r.get("s") is not None
            }
        )
        body = []
        for m in methods_of(payload):
            cells = [m]
            for s in ss:
                r = row(payload, m, d, s)
                cells.append(
                    "-" if r is None else f"{r['success_rate']:.3f} / {r['boundary_jump']:.3f}"
                )
            body.append(cells)
        out.append(
            f"Δ = {d}, mean over {', '.join(cfg['tasks'])}, {cfg['n']} rollouts per point; "
            "success / boundary jump per execution horizon s:\n\n"
            + md(["method", *(f"s={s}" for s in ss)], body)
        )
    return "\n\n".join(out)


def rollforward(payload: dict[str, Any]) -> str:
    """Error of the analytic roll-forward (the action space's rules: absolute q <- the last
    target) and of the fitted lag, relative to the motion over Δ, per state dim; a dim that
    is 1.00 for every estimator, task and Δ (never predicted) is named below instead."""
    dims = list(payload["state_dims"])
    cfg = payload["config"]
    rows = payload["results"]
    ests = ("space", "fitted")
    flat = [
        i
        for i in range(len(dims))
        if all(
            f"{by[e][i]:.2f}" == "1.00" for r in rows for by in r["errors"].values() for e in ests
        )
    ]
    shown = [i for i in range(len(dims)) if i not in flat]
    body = []
    for r in rows:
        gain = "/".join(f"{g:.2f}" for g in r["gain"])
        for d, by in r["errors"].items():
            body.append([r["task"], gain, d, *(f"{by[e][i]:.2f}" for e in ests for i in shown)])
    head = (
        f"{cfg['suite'].capitalize()} suite, {cfg['action_kind']} actions, {cfg['episodes']} expert episodes "
        "per task; error = rms(prediction − s_{t+Δ}) / rms(s_{t+Δ} − s_t) per state dim "
        "(1 = no better than no roll-forward); analytic = the last target, fitted = the same "
        "with the fitted servo gain."
    )
    header = [
        "task",
        "fitted gain",
        "Δ",
        *(f"{label} {dims[i]}" for label in ("analytic", "fitted") for i in shown),
    ]
    out = f"{head}\n\n" + md(header, body)
    if flat:
        out += (
            f"\n\n{', '.join(dims[i] for i in flat)}: 1.00 for both estimators, every task and Δ."
        )
    return out


def image_offsets(payload: dict[str, Any]) -> str:
    """`vlash.bench.image_offsets`: per variant and δ, the chunk's rms error against the
    offset label under the three inputs, mean ± 95 % over training seeds."""
    cfg = payload["config"]
    body = []
    for r in payload["results"]:
        cells = [r["variant"], str(r["delta"]), f"{r['arm_px']:.1f}"]
        cells += [f"{r[c]:.3f} ±{r[f'{c}_ci95']:.3f}" for c in ("stale", "synced", "fresh")]
        cells += [f"{r['arm_cost']:+.3f}", f"{r['world_cost']:+.3f}"]
        body.append(cells)
    rms = payload["results"][0]["label_rms"]
    head = (
        f"{cfg['task']}, small VLA on {cfg['envs']} held-out expert episodes "
        f"({payload['samples']} samples), {len(cfg['checkpoints'])} training seeds; rms error "
        f"of the chunk against the offset label a_(t+δ : t+δ+{payload['horizon']}) (the "
        f"label's own rms: {rms:.3f}), mean ± 95 % over seeds. stale: frame at t, state at t+δ "
        "(the training pair, VLASH's input); synced: the frame's arm redrawn at t+δ; fresh: "
        "the frame of t+δ. arm px: how far the end effector moved in δ ticks, in pixels."
    )
    header = ["variant", "δ", "arm px", "stale", "synced", "fresh", "arm cost", "world cost"]
    return f"{head}\n\n" + md(header, body)


TABLES = (
    Table("v2_image_offsets", ("image_offsets.json",), image_offsets),
    Table(
        "v2_expert_ceilings",
        ("expert_delays_v2_kinematic.json", "expert_delays_v2_dynamics.json"),
        expert_ceilings,
    ),
    Table("v2_dynamics_delta", ("bench_delays_v2_dynamics_delta.json",), sweep),
    Table("v2_dynamics_absolute", ("bench_delays_v2_dynamics_absolute.json",), sweep),
    Table("v2_kinematic_absolute", ("bench_delays_v2_kinematic_absolute.json",), sweep),
    Table("v2_s_sweep", ("bench_delays_v2_dynamics_delta_s_sweep.json",), s_sweep),
    Table("v2_kinematic_image", ("bench_delays_v2_kinematic_image.json",), sweep_no_jump),
    Table("v2_rollforward", ("rollforward_dynamics_absolute.json",), rollforward),
)
