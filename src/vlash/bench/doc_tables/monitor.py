"""The roll-forward monitor's false alarms and detections (docs/own-env.md), from
`python -m vlash.bench.monitor --json docs/results/bench_monitor.json`."""

from __future__ import annotations

from typing import Any

from vlash.bench.doc_tables import Table, md


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.1f} %"


def monitor(payload: dict[str, Any]) -> str:
    """One row per (suite, action kind, space); one column per rule: the share of sessions
    it warned in (false alarms on the correct space, detections on the wrong ones)."""
    rules = list(payload["rules"])
    by = {(s["suite"], s["action_kind"], s["space"], s["rule"]): s for s in payload["summary"]}
    keys = sorted({k[:3] for k in by}, key=lambda k: (k[0], k[1], k[2] != "correct", k[2]))
    body = []
    for suite, kind, space in keys:
        first = by[(suite, kind, space, rules[0])]
        stopped = first["stopped_before_a_check"]
        body.append(
            [suite, kind, space, str(first["runs"]) + (f" (+{stopped} stopped)" if stopped else "")]
            + [_pct(by[(suite, kind, space, r)]["alarm_rate"]) for r in rules]
        )
    c = payload["config"]
    note = (
        f"\n\nSessions of {c['episodes']} episodes each (from rest), {c['sessions']} per task and Δ; "
        f"tasks {', '.join(c['tasks'])}; Δ in {c['delays']}; warned = the share of sessions "
        "the rule reported (on `correct`: false alarms; on a wrong space: detections); "
        "`stopped`: sessions whose first chunk already failed (no check to judge). "
        f"{len(payload['runs'])} sessions in {payload['wall_s']:.0f} s."
    )
    return md(["suite", "actions", "space", "sessions", *rules], body) + note


TABLES = (Table("monitor", ("bench_monitor.json",), monitor),)
