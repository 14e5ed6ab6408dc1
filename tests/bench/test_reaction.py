import json
from pathlib import Path

import numpy as np
import pytest

from vlash.bench import reaction
from vlash.core import features
from vlash.policies.padded import PaddedLatency
from vlash.runtime.clock import SimClock, WallClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.interfaces import StagedChunkPolicy
from vlash.runtime.timeline import InferenceRecord, Timeline
from vlash.runtime.workers import SimulatedDelayWorker, ThreadWorker
from vlash.sim.reacher import JointReacher, ReacherConfig, TrackingPolicy

P = 0.02  # 50 Hz


def test_formulas_and_the_papers_numbers():
    assert reaction.delay_ticks(0.0232, P) == 2
    assert reaction.delay_ticks(0.0484, P) == 3
    assert reaction.delay_ticks(0.04, P) == 3  # lands after the poll of tick 2
    sync = reaction.formulas("sync", 0.0232, P, 25)
    assert sync["formula_max_ms"] == pytest.approx(546.4)  # D + 2L
    assert sync["formula_max_ms_ticks"] == pytest.approx(580.0)  # D + 2 * 2P
    vl = reaction.formulas("vlash", 0.0232, P, 25)
    assert vl["formula_max_ms"] == pytest.approx(46.4)
    assert vl["formula_max_ms_ticks"] == pytest.approx(80.0)
    paper = reaction.paper_table()
    assert [round(paper[g]["speedup_vs_sync"], 1) for g in paper] == [11.8, 9.5, 8.7]
    assert paper["H100"]["speedup_vs_rtc"] == pytest.approx(96.8 / 46.4)


def sim_run(mode, event_times, trigger="period"):
    """Reacher + scripted policy under the simulated clock: K=4, H=8, Δ=2."""
    robot = reaction.TimedEvents(
        JointReacher(1, ReacherConfig(action_kind="absolute")),
        event_times,
        period_s=P,
        real_time=False,
    )
    policy = TrackingPolicy(chunk_size=8)
    eng = Engine(
        robot,
        SimulatedDelayWorker(policy, 2),
        EngineConfig(mode=mode, execution_horizon=4, trigger=trigger),
        SimClock(1 / P),
    )
    return eng.run(30), robot


def test_measured_reaction_under_the_simulated_clock_is_exact():
    # Sync: captures at ticks 0, 6, 12, 18 (Δ + K = 6), chunk from capture c acts at c + 2.
    # Event at 6.5 P: observable at tick 7, captured at 12, acted on at 14 -> 7.5 P.
    # Event at 6 P: in tick 6's observation -> acted on at 8 -> 2 P.
    # Event just after tick 6's capture: the worst case, 14 - 6 = K + 2Δ ticks.
    tl, robot = sim_run("sync", [6 * P, 6 * P + 1e-9, 6.5 * P])
    assert robot.event_ticks == [6, 7, 7]
    got = [r for r, _ in reaction.reactions_s(tl, robot)]
    assert got == pytest.approx([2 * P, 8 * P, 7.5 * P])
    assert max(got) == pytest.approx(
        reaction.formulas("sync", 0.03, P, 4)["formula_max_ms_ticks"] / 1e3
    )
    # VLASH back to back: captures every Δ = 2 ticks (0, 2, 4, ...), acts 2 ticks later.
    tl, robot = sim_run("vlash", [6 * P + 1e-9, 6.5 * P], trigger="back_to_back")
    got = [r for r, _ in reaction.reactions_s(tl, robot)]
    assert got == pytest.approx([4 * P, 3.5 * P])  # 2Δ ticks is the sup
    # and the chunk that reacts was conditioned on the observation after the jump
    rec = next(r for r in tl.inferences if r.start_tick == 8)
    assert tl.first_executed_ticks()[rec.request_id] == 10


def _timeline(chunk_ids, starts):
    tl = Timeline(mode="x", period_s=P, real_time=False, execution_horizon=4, horizon=8)
    for t, c in enumerate(chunk_ids):
        tl.record_tick(
            t, t * P, c, 0 if c >= 0 else -1, "" if c >= 0 else "starved", None, np.zeros((1, 1))
        )
    for i, s in enumerate(starts):
        tl.inferences.append(InferenceRecord(i, s, s * P, None, None, 0, 2))
    return tl


def test_reaction_tick_is_the_earliest_post_event_action():
    # chunk 1 (started at 3, after the event at 2) never executed; chunk 2 (started at 4) did
    tl = _timeline([0, 0, 0, 0, 0, 0, 2, 2], [0, 3, 4])
    assert tl.reaction_tick(2) == 6
    # a later request whose chunk ran first: the earliest action counts, not request order
    tl = _timeline([0, 0, 0, 0, 2, 2, 1, 1], [0, 3, 4])
    assert tl.reaction_tick(2) == 4
    tl.events = [2, 7]  # the run ends before anything reacts to the event at 7
    assert tl.reaction_tick(7) is None
    assert tl.reaction_ticks() == [2]


def test_stage_records_exist_and_are_ordered():
    policy = PaddedLatency(TrackingPolicy(chunk_size=8), 0.012)
    assert isinstance(policy, StagedChunkPolicy)
    assert not isinstance(TrackingPolicy(), StagedChunkPolicy)
    eng = Engine(
        JointReacher(1, ReacherConfig(action_kind="absolute")),
        ThreadWorker(policy),
        EngineConfig(mode="vlash", execution_horizon=4, trigger="back_to_back"),
        WallClock(50.0),
    )
    tl = eng.run(25)
    assert len(tl.capture_s) == len(tl.ticks) and min(tl.capture_s) >= 0
    ran = [r for r in tl.inferences if r.to_first_action_s is not None]
    assert ran
    for rec in ran:
        st = rec.stage_seconds()
        assert list(st) == ["capture", "dispatch", "inference", "padding", "to_first_action"]
        assert all(v >= 0 for v in st.values())
        assert st["inference"] + st["padding"] >= 0.012
    stats = reaction.stage_stats(tl)
    assert list(stats)[-1] == "total" and stats["total"]["p50_ms"] >= 12.0
    # simulated clock: stages from the policy, no wall-clock hand-off
    sim = Engine(
        JointReacher(1, ReacherConfig(action_kind="absolute")),
        SimulatedDelayWorker(PaddedLatency(TrackingPolicy(chunk_size=8), 0.0), 1),
        EngineConfig(mode="sync", execution_horizon=4),
        SimClock(),
    ).run(8)
    rec = sim.inferences[0]
    assert list(rec.stages) == ["inference", "padding"] and rec.to_first_action_s is None


def test_small_vla_stages_match_infer():
    policy = reaction.SmallVLAFactory(horizon=8, warm_rtc=False)()
    assert isinstance(policy, StagedChunkPolicy)
    obs = {
        features.STATE: np.zeros((1, 2)),
        "observation.images.top": np.zeros((1, 64, 64, 3), np.uint8),
        features.TASK: ["reach"],
    }
    chunk, stages = policy.infer_staged(obs)
    assert list(stages) == ["preprocess", "inference", "postprocess"]
    assert chunk.shape == (1, 8, 2) and np.isfinite(chunk).all()
    same = reaction.SmallVLAFactory(horizon=8, warm_rtc=False)()  # same seeds
    np.testing.assert_array_equal(same.infer(obs), chunk)


def test_quick_path_writes_every_field(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = reaction.main(
        [
            "--quick",
            "--seconds", "1.4",
            "--warmup-s", "0.3",
            "--events", "20",
            "--modes", "sync", "vlash",
            "--latencies-ms", "23.2",
            "--json", str(out),
        ]
    )  # fmt: skip
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["fps"] == 50.0
    for mode in ("sync", "vlash"):
        row = res["modes"][mode]
        for key in ("latency_ms", "max_reaction_ms", "mean_reaction_ms", "formula_max_ms"):
            assert row[key] > 0, (mode, key)
        assert row["events"] > 0
    assert res["modes"]["sync"]["formula_max_ms"] == pytest.approx(546.4)
    assert res["speedup_max_vs_sync"]["vlash"] > 1
    assert set(res["tiny_model"]) == {"sync", "vlash"}
    assert res["tiny_model"]["vlash"]["latency_source"] == "measured p50"
    assert len(res["stages"]) == 4
    for st in res["stages"].values():
        names = list(st)
        assert names[0] == "capture" and names[-1] == "total" and "to_first_action" in names
        assert all(v["p99_ms"] >= v["p50_ms"] >= 0 for v in st.values())
    assert {"vlash_over_sync", "within_one_period_of_formula"} <= set(res["targets"])
    assert res["paper"]["H100"]["speedup_vs_sync"] == pytest.approx(546.4 / 46.4)
    assert res["machine"]["cpu_count"] >= 1
    assert "Sync / VLASH max reaction" in capsys.readouterr().out


def test_training_time_rtc_modes_and_their_inference_ratio_to_sync(tmp_path):
    out = tmp_path / "r.json"
    rc = reaction.main(
        [
            "--seconds", "1.4",
            "--warmup-s", "0.3",
            "--events", "20",
            "--modes", "sync", "rtc_train", "vlash_rtc_train",
            "--latencies-ms", "23.2",
            "--json", str(out),
        ]
    )  # fmt: skip
    assert rc == 0
    res = json.loads(out.read_text())
    for mode in ("rtc_train", "vlash_rtc_train"):
        assert res["modes"][mode]["latency_ms"] == 23.2  # VLASH's latency, not RTC's
        assert res["modes"][mode]["events"] > 0
        assert res["tiny_model"][mode]["inferences"] > 0
        # the ratio is measured (its goal, <= 1.01, is the benchmark's verdict, not a test
        # bound: a shared CI machine's timing noise is larger than 1 %)
        assert 0 < res["inference_ratio_vs_sync"][mode] < 3
    assert set(res["targets"]["inference_ratio_vs_sync_at_most_goal"]) == {
        "rtc_train",
        "vlash_rtc_train",
    }


def test_plot_draws_the_shipped_json(tmp_path):
    root = Path(__file__).resolve().parents[2]
    payload = json.loads((root / "docs/results/bench_reaction.json").read_text())
    out = reaction.plot(payload, tmp_path / "r.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000


def test_plot_only_redraws_alone_in_either_spelling(tmp_path, capsys):
    """--plot-only JSON (or --plot_only=JSON) redraws the PNG beside the JSON and runs nothing;
    with any other option it is a usage error (exit 2)."""
    root = Path(__file__).resolve().parents[2]
    src = tmp_path / "r.json"
    src.write_text((root / "docs/results/bench_reaction.json").read_text())
    for argv in (["--plot-only", str(src)], [f"--plot_only={src}"]):
        assert reaction.main(argv) == 0
        assert src.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(SystemExit) as e:
        reaction.main(["--plot-only", str(src), "--quick"])
    assert e.value.code == 2 and "takes no other option" in capsys.readouterr().err
