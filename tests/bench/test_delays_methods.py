"""`vlash bench delays` on equal terms: A2C2 methods end to end (tiny checkpoints and heads,
two training seeds pooled), every method at a point facing the same initial states and noise,
rows carrying seeds and budgets, and --help naming every valid method."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.procs import alive as _alive
from tests.procs import children as _children
from vlash.bench import delays, delays_train
from vlash.runtime import methods
from vlash.sim.tasks.base import ArmTask

TINY = [
    "--tasks",
    "goalie",
    "--episodes",
    "16",
    "--steps",
    "10",
    "--width",
    "16",
    "--channel-hidden",
    "32",
    "--batch-size",
    "32",
    "--corrector-steps",
    "20",
    "--corrector-anchors",
    "512",
]


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """Two training seeds' sets: plain, offsets and their A2C2 heads (naive, vlash)."""
    roots = []
    for seed in (0, 1):
        root = tmp_path_factory.mktemp(f"seed{seed}")
        delays_train.main(
            [
                *TINY,
                "--variants",
                "plain",
                "offsets",
                "--correctors",
                "a2c2",
                "vlash_a2c2",
                "--seed",
                str(seed),
                "--out",
                str(root),
            ]
        )
        roots.append(root)
    return roots


def test_registry_has_a2c2_and_its_combinations():
    m = methods.METHODS
    assert (m["a2c2"].mode, m["a2c2"].variant, m["a2c2"].corrector) == ("naive", "plain", True)
    assert (m["vlash_a2c2"].mode, m["vlash_a2c2"].variant) == ("vlash", "offsets")
    assert (m["rtc_train_a2c2"].mode, m["rtc_train_a2c2"].variant) == ("rtc_train", "rtc_train")
    assert m["vlash_a2c2"].label == "vlash_analytic+a2c2"
    assert set(delays.CORRECTOR_METHODS) == {"a2c2", "vlash_a2c2", "rtc_train_a2c2"}
    assert "vlash_lag" not in delays.METHODS  # the manipulation suite's servo model only


def test_help_lists_every_valid_method(capsys):
    with pytest.raises(SystemExit):
        delays.main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    for name in delays.METHODS:
        assert f"{name}:" in out, name


def test_missing_head_names_the_command_that_trains_it(seeds, tmp_path, capsys):
    import shutil

    plain = delays_train.checkpoint_dir(seeds[0], "goalie", "plain")
    shutil.copytree(plain, delays_train.checkpoint_dir(tmp_path, "goalie", "plain"))
    with pytest.raises(SystemExit):
        delays.main(["--tasks", "goalie", "--methods", "a2c2", "--checkpoints", str(tmp_path)])
    err = capsys.readouterr().err
    assert "A2C2 head" in err and "--correctors a2c2" in err and "--variants plain" in err
    assert "1 checkpoint(s) missing" in err


def test_every_method_at_a_point_faces_the_same_initial_states_and_noise(seeds, monkeypatch):
    seen: list[tuple] = []
    reset = ArmTask.reset

    def recording_reset(self, seed=None):
        reset(self, seed)
        obs = self.get_observation()
        seen.append(
            (
                seed,
                np.asarray(obs["observation.state"]).tobytes(),
                np.asarray(obs["observation.environment_state"]).tobytes(),
                self.noise_rng.normal(size=4).tobytes(),  # the action-noise stream's head
            )
        )

    monkeypatch.setattr(ArmTask, "reset", recording_reset)
    cache = delays.PolicyCache(seeds[0])
    for name in ("sync", "naive", "vlash", "a2c2", "vlash_a2c2"):
        d = 0 if name == "sync" else 2
        delays.evaluate_point("goalie", name, d, 2, 4, cache, seed=5)
    assert len(seen) >= 5  # each point resets its task at least once (the engine's reset)
    assert all(s == seen[0] for s in seen), "a method saw other initial states or noise"
    assert seen[0][0] == 5


def test_a2c2_sweep_pools_training_seeds_and_records_budgets(seeds, tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = delays.main(
        [
            "--tasks",
            "goalie",
            "--methods",
            "sync",
            "naive",
            "a2c2",
            "vlash",
            "vlash_a2c2",
            "--delays",
            "0",
            "2",
            "--horizons",
            "--n",
            "4",
            "--jobs",
            "1",
            "--latency-models",
            "fixed",
            "lognormal",
            "--checkpoints",
            *map(str, seeds),
            "--out",
            str(tmp_path / "o"),
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    data = json.loads(out.read_text())
    rows = [
        r
        for r in data["results"]
        if r["task"] == "goalie"
        and r["horizon"] == max(r["delay"], 1)
        and r["latency_model"] == "fixed"
    ]
    by = {(r["method"], r["delay"]): r for r in rows}
    for key in (("naive", 2), ("a2c2", 2), ("vlash_a2c2", 2), ("sync", 0)):
        r = by[key]
        assert r["training_seeds"] == [0, 1] and r["n_seeds"] == 2 and r["n"] == 8
        assert len(r["per_seed"]) == 2
        assert r["success_rate"] == pytest.approx(np.mean(r["per_seed"]))
        assert r["train_steps"] == 10 and r["chunk"] == 8 and r["latency_model"] == "fixed"
        assert r["env_seed"] == 0 and len(r["checkpoint_id"]) == 2
        assert all(not str(c).startswith("/") for c in r["checkpoint_id"])  # no machine paths
    assert by[("a2c2", 2)]["corrector_steps"] == 20 and by[("a2c2", 2)]["corrector_ms_p50"] > 0
    assert by[("naive", 2)]["corrector_steps"] is None
    assert data["corrector_ms_p50"] > 0 and data["corrector_ms_p99"] >= data["corrector_ms_p50"]
    mean = [r for r in data["results"] if r["task"] == "mean" and r["method"] == "a2c2"]
    assert mean and mean[0]["training_seeds"] == [0, 1] and mean[0]["train_steps"] == 10
    printed = capsys.readouterr().out
    assert "a2c2" in printed and "dynamics" not in printed
    assert "kinematic-delta-symbolic-lognormal" in printed  # its own tables
    var = [
        r for r in data["results"] if r["latency_model"] == "lognormal" and r["task"] == "goalie"
    ]
    assert {r["method"] for r in var} == {"sync", "naive", "a2c2", "vlash", "vlash_a2c2"}
    for r in var:
        if r["method"] != "sync":
            assert r["delay_mean"] is not None
    assert all(r["delay_max"] == 0 for r in var if r["method"] == "sync")  # sync: no latency


@pytest.mark.parametrize(
    "chunk, delay, kind, task",
    [(8, 2, "delta", "goalie"), (16, 8, "delta", "goalie"), (8, 2, "absolute", "goalie")]
    + [(32, 12, "delta", "balance")],  # H = 32 ships balance only (CPU budget)
)
def test_study_runs_on_the_shipped_checkpoints(chunk, delay, kind, task, tmp_path):
    """`--study H` on a fresh clone: the shipped three training seeds' checkpoints and heads,
    pooled, every row carrying the equal budgets, its chunk size and its d_max."""
    out = tmp_path / "study.json"
    rc = delays.main(
        [
            "--study",
            str(chunk),
            "--quick",
            "--action-kinds",
            kind,
            "--tasks",
            task,
            "--methods",
            "naive",
            "a2c2",
            "--delays",
            str(delay),
            "--n",
            "2",
            "--latency-models",
            "fixed",
            "--jobs",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    data = json.loads(out.read_text())
    rows = [r for r in data["results"] if r["task"] == task]
    assert {r["method"] for r in rows} == {"naive", "a2c2"}
    for r in rows:
        assert r["suite"] == "dynamics" and r["action_kind"] == kind
        assert r["training_seeds"] == list(delays.STUDY["seeds"]) and r["n"] == 6
        assert r["train_steps"] == delays.STUDY["steps"] and r["chunk"] == chunk
        assert r["d_max"] == 0  # both run on the plain checkpoint
    a2c2_row = next(r for r in rows if r["method"] == "a2c2")
    assert a2c2_row["corrector_steps"] == delays_train.CORRECTOR_STEPS
    assert data["corrector_ms_p50"] > 0


def test_the_image_study_runs_on_the_shipped_image_checkpoints(tmp_path, capsys):
    """`--study --observations=image` on a fresh clone: the small VLA on rendered frames,
    plain and offsets of three training seeds pooled; a method without image checkpoints
    (A2C2: no heads) is left out and said so."""
    out = tmp_path / "image.json"
    argv = ["--study", "--observations=image", "--quick", "--methods=naive,vlash,a2c2",
            "--delays=2", "--n=2", "--jobs=1", f"--out={tmp_path / 'o'}", f"--json={out}"]  # fmt: skip
    assert delays.main(argv) == 0
    assert "a2c2 is left out of kinematic-delta-image" in capsys.readouterr().out
    rows = [r for r in json.loads(out.read_text())["results"] if r["task"] == "whack_a_mole"]
    assert {r["method"] for r in rows} == {"naive", "vlash"}
    for r in rows:
        assert (r["suite"], r["action_kind"], r["observation"]) == ("kinematic", "delta", "image")
        assert r["training_seeds"] == list(delays.STUDY["seeds"]) and r["n"] == 6
        assert r["train_steps"] == delays.IMAGE_STUDY["steps"] and r["chunk"] == 8
    assert {r["d_max"] for r in rows} == {0, 4}  # naive on plain, vlash on offsets
    with pytest.raises(SystemExit):  # one sweep, one observation kind
        delays.main(["--study", "--observations=image,symbolic", "--n=2"])


def test_the_quick_study_covers_both_suites_both_action_kinds_and_images(tmp_path):
    """`--study --quick` with nothing restricted runs the symbolic study (dynamics, delta and
    absolute) and its image part (kinematic, frames) and writes one merged JSON."""
    out = tmp_path / "quick.json"
    argv = ["--study", "--quick", "--methods=naive", "--delays=2", "--n=1", "--jobs=1",
            f"--out={tmp_path / 'o'}", f"--json={out}"]  # fmt: skip
    assert delays.main(argv) == 0
    rows = json.loads(out.read_text())["results"]
    axes = {(r["suite"], r["action_kind"], r["observation"]) for r in rows}
    assert axes == {
        ("dynamics", "delta", "symbolic"),
        ("dynamics", "absolute", "symbolic"),
        ("kinematic", "delta", "image"),
    }
    assert (tmp_path / "o" / "delays.json").is_file()


def test_chunk_size_and_dmax_are_training_settings(seeds, tmp_path, capsys):
    """--horizon / --max-offset: H and d_max for the offsets, training-time RTC and the heads;
    a cached checkpoint of another H is refused, not silently reused."""
    from vlash.policies import a2c2, pretrained

    args = [*TINY, "--variants", "offsets", "rtc_train", "--out", str(tmp_path)]
    args += ["--horizon", "12", "--max-offset", "6", "--correctors", "vlash_a2c2"]
    assert delays_train.main(args) == 0
    off = pretrained.read_meta(delays_train.checkpoint_dir(tmp_path, "goalie", "offsets"))
    assert off.horizon == 12 and list(off.trained_offsets) == list(range(7))
    rtc = delays_train.checkpoint_dir(tmp_path, "goalie", "rtc_train")
    assert pretrained.read_meta(rtc).horizon == 12
    head = delays_train.corrector_dir(
        delays_train.checkpoint_dir(tmp_path, "goalie", "offsets"), "vlash"
    )
    assert a2c2.read_meta(head).max_delay == 6
    with pytest.raises(SystemExit):
        delays_train.main([*TINY, "--variants", "offsets", "--out", str(tmp_path)])
    assert "chunk H=12, not 8" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        delays_train.main([*TINY, "--horizon", "8", "--max-offset", "8", "--out", str(tmp_path)])
    # the sweep runs at the checkpoints' H (rtc timing at Δ = 6, K = 6 needs H >= 12) ...
    out = tmp_path / "h12.json"
    sweep = [
        "--tasks",
        "goalie",
        "--methods",
        "rtc_train",
        "--delays",
        "6",
        "--horizons",
        "--n",
        "2",
    ]
    sweep += ["--jobs", "1", "--out", str(tmp_path / "o"), "--checkpoints", str(tmp_path)]
    assert delays.main([*sweep, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["config"]["H"] == 12 and {r["chunk"] for r in data["results"]} == {12}
    # ... and one sweep never mixes two chunk sizes
    capsys.readouterr()
    with pytest.raises(SystemExit):
        mixed = ["--tasks", "goalie", "--methods", "vlash", "--delays", "2", "--horizons"]
        mixed += ["--n", "2", "--jobs", "1", "--out", str(tmp_path / "o2"), "--checkpoints"]
        delays.main([*mixed, str(tmp_path), str(seeds[0])])
    assert "two chunk sizes" in capsys.readouterr().err


def test_ship_copies_what_loading_needs_and_the_sweep_runs_on_it(seeds, tmp_path):
    from vlash.bench import ship
    from vlash.policies import a2c2, pretrained

    dst = tmp_path / "shipped"
    dirs = ship.ship(seeds[0], dst)
    names = sorted(d.name for d in dirs)
    assert names == [
        "goalie-delta-offsets",
        "goalie-delta-offsets-a2c2-vlash",
        "goalie-delta-plain",
        "goalie-delta-plain-a2c2-naive",
    ]
    files = {f.name for f in dst.rglob("*") if f.is_file()}
    assert "optimizer_state.pt" not in files and "metrics.jsonl" not in files
    head = dst / "goalie-delta-plain-a2c2-naive"
    assert a2c2.read_meta(head).base == "goalie-delta-plain"  # no machine path
    assert pretrained.resolve(dst / "goalie-delta-plain") == dst / "goalie-delta-plain"
    out = tmp_path / "b.json"
    args = ["--tasks", "goalie", "--methods", "a2c2", "--delays", "1", "--horizons"]
    args += ["--n", "2", "--jobs", "1", "--checkpoints", str(dst), "--out", str(tmp_path / "o")]
    assert delays.main([*args, "--json", str(out)]) == 0
    assert json.loads(out.read_text())["results"][0]["corrector_steps"] == 20
    with pytest.raises(ValueError, match="no checkpoint"):
        ship.ship(tmp_path / "o", tmp_path / "x")
    assert ship.main([str(seeds[1]), str(tmp_path / "cli")]) == 0  # the command line
    assert (tmp_path / "cli" / "goalie-delta-plain-a2c2-naive" / a2c2.WEIGHTS).is_file()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_of_the_sweep_leaves_no_worker_running(seeds, tmp_path):
    """A sweep ended by SIGTERM (a timeout) takes its pool workers with it."""
    cmd = [sys.executable, "-m", "vlash.cli", "bench", "delays", "--tasks", "goalie", "--methods"]
    cmd += ["naive", "vlash", "--delays", "0", "1", "2", "3", "4", "--horizons", "--n", "256"]
    cmd += ["--jobs", "2", "--checkpoints", str(seeds[0]), "--out", str(tmp_path / "o")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while time.monotonic() < deadline and proc.poll() is None:
            workers = [c for c in _children(proc.pid) if _alive(c)]
            if len(workers) >= 2:
                break
            time.sleep(0.2)
        assert len(workers) >= 2, "the pool did not start"
        partial = tmp_path / "o" / "delays.partial.jsonl"
        while time.monotonic() < deadline and not (partial.is_file() and partial.stat().st_size):
            time.sleep(0.2)  # the workers are running points
        assert partial.stat().st_size
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 5  # the bound for every command's workers
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not [w for w in workers if _alive(w)]
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_fitted_roll_forward_is_the_calibrated_servo():
    """vlash_fitted / vlash_fitted_no_offsets roll absolute targets forward through the gains
    `calibrate` fits from expert demos (the servo closes part of the gap per tick); on the
    kinematic arm the fit is the identity."""
    from vlash.sim import tasks

    assert {"vlash_fitted", "vlash_fitted_no_offsets"} <= set(delays.SWEEP_METHODS)
    servo = tasks.make_task("goalie", 1, action_kind="absolute", suite="dynamics")
    fitted = delays.fitted_space("goalie", "dynamics", "absolute", 0.1, servo.action_space)
    assert fitted.lags and all(0.1 < g < 0.9 for g in fitted.gain)
    arm = tasks.make_task("goalie", 1, action_kind="delta")
    same = delays.fitted_space("goalie", "kinematic", "delta", 0.0, arm.action_space)
    np.testing.assert_allclose(same.scale, 1.0, atol=1e-6)
    assert not same.lags


def test_the_quick_study_covers_both_action_kinds_and_the_full_one_delta():
    quick = delays.study_defaults(delays.DelaysBenchConfig(study=8, quick=True))
    full = delays.study_defaults(delays.DelaysBenchConfig(study=8))
    assert quick.action_kinds == ("delta", "absolute") and quick.delays == (0, 2, 4)
    assert full.action_kinds == ("delta",) and set(quick.methods or ()) == set(delays.STUDY_METHODS)
