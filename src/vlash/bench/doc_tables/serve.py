"""Remote inference beside LeRobot's PolicyServer (`vlash bench serve`, docs/remote.md)."""

from __future__ import annotations

from typing import Any

from vlash.bench.doc_tables import Table, md_header, md_row

STACKS = {
    "vlash": "vlash serve",
    "lerobot": "LeRobot gRPC",
    "openpi": "openpi's server (vlash's runtime in front)",
}
# what the bytes are, in a word (the JSON's `bytes_per_obs_source` says it in full)
WIRE = {
    "vlash": "msgpack, raw uint8",
    "lerobot": "pickle in protobuf",
    "openpi": "msgpack, raw uint8",
}
# the targets `vlash.bench.serve.targets` checks: not measurements
TARGET_OVERHEAD_MS, TARGET_RATIO = 5.0, 0.5


def _ticks(r: dict[str, Any]) -> str:
    cell = f"{100 * r['ticks_executed_frac']:.1f} %"
    if r.get("stall_ticks_after_first") is not None:
        cell += f" ({r['stall_ticks_after_first']} stall ticks)"
    return cell


def side_by_side(payload: dict[str, Any]) -> str:
    """Per camera and stack: latency, overhead, policy call, ticks, jitter, bytes; the lower
    overhead p50 of each camera in bold; then the load and fault runs and the targets."""
    head = [
        "camera",
        "stack",
        "obs->action p50 / p99",
        "overhead p50 / p99",
        "policy call p50",
        "ticks executed",
        "jitter p99",
        "bytes / obs",
        "requests",
    ]
    out = md_header(head)
    for camera, stacks in payload["by_camera"].items():
        openpi = payload.get("openpi") or {}
        if openpi.get("camera") == camera and "skipped" not in openpi:
            stacks = {**stacks, "openpi": openpi}
        best = min(stacks[s]["overhead_p50_ms"] for s in STACKS if s in stacks)
        for key, label in STACKS.items():
            r = stacks.get(key)
            if r is None:
                continue
            p50 = f"{r['overhead_p50_ms']:.1f}"
            if r["overhead_p50_ms"] == best:
                p50 = f"**{p50}**"
            name = label if r.get("measured_in_this_run", True) else f"{label} (not measured)"
            out.append(
                md_row(
                    [
                        camera,
                        name,
                        f"{r['obs_to_action_p50_ms']:.1f} / {r['obs_to_action_p99_ms']:.1f} ms",
                        f"{p50} / {r['overhead_p99_ms']:.1f} ms",
                        f"{r['policy_call_p50_ms']:.1f} ms",
                        _ticks(r),
                        f"{r['jitter_p99_ms']:.1f} ms",
                        f"{r['bytes_per_obs'] / 1000:.1f} kB ({WIRE[key]})",
                        str(r["requests"]),
                    ]
                )
            )
    out.append("")
    t, v = payload["targets"], payload["vlash"]
    ratio = t["overhead_ratio_vs_lerobot"]
    verdict = {True: "met", False: "not met"}
    out.append(
        f"vlash's overhead p50 at {v['camera']}: {v['overhead_p50_ms']:.1f} ms, "
        + (f"{ratio:.2f}x LeRobot's" if ratio is not None else "LeRobot's not measured")
        + f" (targets, not measurements: <= {TARGET_OVERHEAD_MS:g} ms, "
        f"{verdict[t['overhead_p50_le_5ms_224']]}; <= {TARGET_RATIO:g}x LeRobot's in the same "
        f"run, {verdict[t['overhead_le_half_lerobot_same_run']]}; "
        + (
            f">= 99.9 % of ticks executed after the first chunk, "
            f"{verdict[t['ticks_executed_999']]} ({100 * v['ticks_executed_frac']:.1f} %); "
            f"jitter p99 <= LeRobot's in the same run, "
            f"{verdict[t['jitter_p99_le_lerobot_same_run']]})."
            if "ticks_executed_999" in t
            else f"100 % of ticks executed, {verdict[t['ticks_executed_100pct']]})."
        )
    )
    out += ["", md_row(["clients on one server", "obs->action p99", "errors"]), "|---|---|---|"]
    for r in payload["load"]:
        out.append(md_row([str(r["clients"]), f"{r['p99_ms']:.0f} ms", str(r["errors"])]))
    a = payload.get("attack")
    if a:
        ratio = a.get("good_client_p99_ratio")
        got = (
            f"{a['good_client_p99_ms_under_attack']:.0f} ms under attack ({ratio:.2f}x"
            if ratio is not None
            else "no request completed under attack (x"
        )
        out += [
            "",
            f"Attack: {a['slow_connections']} slow connections held open (one byte a second, an "
            f"HTTP upgrade never finished): a connected client's round trip p99 "
            f"{a['good_client_p99_ms_alone']:.0f} ms alone, {got}; target, not a measurement: "
            f"<= 2x, {verdict[t.get('attack_good_client_p99_le_2x', False)]}), "
            f"{a['good_client_errors']} errors; the server cut or refused "
            f"{a['slow_cut_by_server']} of the {a['slow_connections']} slow connections.",
        ]
    if payload.get("openpi", {}).get("skipped"):
        out += ["", f"openpi's server: not run ({payload['openpi']['skipped']})."]
    f = payload["faults"]
    out += [
        "",
        f"Faults: {f['malformed_sent']:,} malformed messages -> {f['error_replies']:,} error "
        f"replies, {f['server_crashes']} server crashes; server kill -9'd mid-run -> "
        f"{f['reconnects']} reconnects, {f['stale_actions_executed']} stale actions executed, "
        f"{f['kill9_stall_ticks']} stall ticks while it restarted. Models: {f['model']}.",
    ]
    h0, h1 = payload["host_start"]["loadavg"][0], payload["host_end"]["loadavg"][0]
    c = payload["config"]
    out += [
        "",
        f"{c['duration_s']:g} s per side at {c['fps']:g} Hz, chunk {c['chunk_size']}, execution "
        f"horizon {c['execution_horizon']}; {payload['host_start']['nproc']}-core CPU, 1-minute "
        f"load average {h0:.1f} at the start, {h1:.1f} at the end.",
    ]
    return "\n".join(out) + "\n"


TABLES = (Table("serve", ("bench_serve.json",), side_by_side),)
