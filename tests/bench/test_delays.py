import json
import shutil

import numpy as np
import pytest

from vlash.bench import delays, delays_train
from vlash.bench.delays_train import checkpoint_dir, train_one
from vlash.policies import pretrained


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    """Tiny (untrained-quality) checkpoints for goalie, both variants: plumbing only."""
    root = tmp_path_factory.mktemp("ckpt")
    for variant in ("plain", "offsets"):
        train_one(
            "goalie",
            variant,
            root,
            episodes=16,
            steps=10,
            width=16,
            channel_hidden=32,
            batch_size=32,
            log_every=0,
        )
    return root


def test_method_table_maps_methods_to_engine_modes_and_checkpoints():
    m = delays.METHODS
    assert list(m)[:6] == ["sync", "naive", "rtc", "bid", "vlash", "vlash_no_offsets"]
    assert set(delays.DEFAULT_METHODS) <= set(m)
    assert (m["bid"].mode, m["bid"].rtc_method) == ("rtc", "bid")
    assert (m["rtc"].mode, m["rtc"].rtc_method) == ("rtc", "guided")
    assert (m["vlash"].mode, m["vlash"].variant) == ("vlash", "offsets")
    assert (m["vlash_no_offsets"].mode, m["vlash_no_offsets"].variant) == ("vlash", "plain")
    assert {m[k].variant for k in ("sync", "naive", "rtc", "bid")} == {"plain"}


def test_grid_has_both_panels_sync_at_zero_delay_and_no_duplicates():
    pts = delays.grid(["sync", "naive"], [0, 1, 2, 3, 4], [1, 2, 4, 7], 1)
    assert len(pts) == len(set(pts))
    assert {d for name, d, _ in pts if name == "sync"} == {0}
    assert {k for name, _, k in pts if name == "sync"} == {1, 2, 3, 4, 7}
    assert ("naive", 4, 4) in pts and ("naive", 1, 7) in pts and ("naive", 0, 1) in pts


def test_bad_names_and_impossible_horizons_list_the_valid_choices():
    with pytest.raises(ValueError, match="valid methods") as e:
        delays.method("fast")
    assert "vlash_no_offsets" in str(e.value)
    with pytest.raises(ValueError, match=r"valid K: 1\.\.4"):
        delays.grid(["naive"], [4], [5], 4)  # K=5 at Δ=4 > H - Δ
    with pytest.raises(ValueError, match=r"valid K: 1\.\.6"):
        delays.grid(["bid"], [0], [7], 2)
    assert delays.grid(["vlash"], [4], [8], 4)  # vlash can run K up to H


def test_ci95_is_the_normal_interval():
    assert delays.ci95(0.5, 1024) == pytest.approx(1.96 * 0.5 / 32)
    assert delays.ci95(1.0, 100) == 0.0


def test_cli_rejects_unknown_task_and_method(capsys, ckpts):
    with pytest.raises(SystemExit):
        delays.main(["--tasks", "pong", "--checkpoints", str(ckpts)])
    err = capsys.readouterr().err
    assert "unknown task 'pong'" in err and "whack_a_mole" in err
    with pytest.raises(SystemExit):
        delays.main(["--tasks", "goalie", "--methods", "magic", "--checkpoints", str(ckpts)])
    assert "valid methods" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # catch has no checkpoint here: says how to train it
        delays.main(["--tasks", "catch", "--checkpoints", str(ckpts)])
    assert "python -m vlash.bench.delays_train --tasks catch" in capsys.readouterr().err


def test_checkpoint_of_the_wrong_task_or_action_kind_is_refused(ckpts):
    path = checkpoint_dir(ckpts, "goalie", "plain")
    with pytest.raises(ValueError, match="trained on task 'goalie', not 'catch'"):
        pretrained.load(path, task="catch")
    with pytest.raises(ValueError, match="'delta' actions"):
        pretrained.load(path, task="goalie", action_kind="absolute")
    with pytest.raises(ValueError, match="valid"):
        pretrained.load(path, width=8)
    policy, meta = pretrained.load(path, task="goalie", action_kind="delta", rtc_method="bid")
    assert meta.max_offset == 0 and policy.cfg.rtc_method == "bid"
    offsets_dir = checkpoint_dir(ckpts, "goalie", "offsets")
    assert (offsets_dir / "checkpoints/last/pretrained_model/vlash.json").is_file()
    assert json.loads((offsets_dir / "checkpoints/last/pretrained_model/vlash.json").read_text())[
        "trained_offsets"
    ] == [0, 1, 2, 3, 4]


def test_checkpoint_round_trip_gives_the_same_chunks(ckpts, tmp_path):
    policy, meta = pretrained.load(checkpoint_dir(ckpts, "goalie", "offsets"))
    pretrained.save(policy, tmp_path / "copy", meta)
    again, _ = pretrained.load(tmp_path / "copy", task="goalie")
    obs = {
        "observation.state": np.zeros((3, 2)),
        "observation.environment_state": np.ones((3, policy.cfg.env_dim)),
    }
    policy.generator.manual_seed(5)
    again.generator.manual_seed(5)
    np.testing.assert_allclose(policy.infer(obs), again.infer(obs), atol=1e-6)


def test_sweep_end_to_end_writes_csv_json_png(ckpts, tmp_path):
    out = tmp_path / "out"
    args = ["--tasks", "goalie", "--n", "8", "--delays", "2", "--horizons", "3", "--jobs", "1"]
    args += ["--checkpoints", str(ckpts), "--out", str(out), "--json", str(tmp_path / "r.json")]
    assert delays.main(args) == 0
    data = json.loads((tmp_path / "r.json").read_text())
    res = data["results"]
    assert {r["method"] for r in res} == set(delays.DEFAULT_METHODS)
    assert {r["task"] for r in res} == {"goalie", "mean"}
    for r in res:
        assert set(r) >= {"task", "method", "delay", "horizon", "success_rate", "ci95", "n"}
        assert 0.0 <= r["success_rate"] <= 1.0 and r["n"] == 8
    assert {(r["delay"], r["horizon"]) for r in res if r["method"] == "naive"} == {(2, 2), (1, 3)}
    assert all(r["delay"] == 0 for r in res if r["method"] == "sync")
    assert data["throughput"]["env_steps_per_s"] > 0 and data["throughput"]["policy_calls"] > 0
    assert (out / "delays.png").stat().st_size > 10_000
    assert (out / "delays.csv").read_text().count("\n") == len(res) + 1
    # --resume reuses every finished point (nothing re-run) and reproduces the results
    assert delays.main(["--resume", *args]) == 0
    again = json.loads((tmp_path / "r.json").read_text())
    assert again["throughput"]["points"] == 0
    assert again["throughput"]["resumed_points"] == len([r for r in res if r["task"] != "mean"])
    assert again["results"] == res


def test_checkpoints_from_another_disturbance_are_refused(capsys, ckpts):
    """The demos' disturbance is part of what a checkpoint learned: the sweep will not run
    it at another level, and the training cache will not silently reuse it."""
    meta = pretrained.read_meta(checkpoint_dir(ckpts, "goalie", "plain"))
    assert meta.sim_task.disturbance == delays_train.DISTURBANCE
    with pytest.raises(SystemExit):
        delays.main(["--tasks", "goalie", "--checkpoints", str(ckpts), "--disturbance", "1"])
    err = capsys.readouterr().err
    assert f"disturbance {delays_train.DISTURBANCE} but the sweep runs at 1.0" in err
    with pytest.raises(ValueError, match="pass --force"):
        train_one("goalie", "plain", ckpts, disturbance=1.0, steps=1, log_every=0)
    with pytest.raises(SystemExit):
        delays_train.main(["--tasks", "goalie", "--out", str(ckpts), "--disturbance", "1"])
    assert "was trained at disturbance 0.25, not 1.0" in capsys.readouterr().err
    # a vlash.json without the level: the demos were recorded at the task default
    data = meta.to_dict()
    data["sim_task"].pop("disturbance")
    assert delays_train.checkpoint_disturbance(pretrained.PolicyMeta.from_dict(data)) == 1.0


def test_the_shipped_checkpoints_cover_the_suite_at_its_disturbance():
    from vlash.sim import tasks as _tasks

    root = delays.SHIPPED_CHECKPOINTS
    for task in sorted(_tasks.TASKS):
        for variant in ("plain", "offsets"):  # what ships (the other variants are trained)
            max_offset = delays_train.VARIANTS[variant]
            path = checkpoint_dir(root, task, variant)
            policy, meta = pretrained.load(path, task=task, action_kind="delta")
            assert meta.sim_task is not None
            assert meta.sim_task.disturbance == delays_train.DISTURBANCE
            assert meta.max_offset == max_offset and policy.horizon == delays.HORIZON
            size = sum(f.stat().st_size for f in path.iterdir())
            assert size < 1_000_000


def test_the_default_checkpoints_prefer_the_training_cache_then_the_shipped_ones(
    ckpts, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)  # no outputs/delays/checkpoints here
    cache = delays.PolicyCache(None)
    cache.get("goalie", delays.method("vlash"))
    assert cache.paths[("goalie", "offsets", delays.Setting())] == checkpoint_dir(
        delays.SHIPPED_CHECKPOINTS, "goalie", "offsets"
    )
    # a trained checkpoint in the cache directory takes precedence
    cached = tmp_path / delays_train.DEFAULT_OUT
    cached.mkdir(parents=True)
    src = checkpoint_dir(delays.SHIPPED_CHECKPOINTS, "goalie", "plain")
    shutil.copytree(src, checkpoint_dir(cached, "goalie", "plain"))
    cache = delays.PolicyCache(None)
    cache.get("goalie", delays.method("naive"))
    assert cache.paths[("goalie", "plain", delays.Setting())] == checkpoint_dir(
        delays_train.DEFAULT_OUT, "goalie", "plain"
    )


def test_method_variants_label_the_rtc_masks_bid_and_the_vlash_roll_forwards():
    m = delays.METHODS
    labels = {k: m[k].label for k in ("sync", "naive", "rtc", "rtc_hard", "bid", "vlash")}
    assert labels == {
        "sync": "sync",
        "naive": "naive",
        "rtc": "rtc_soft",
        "rtc_hard": "rtc_hard",
        "bid": "bid",
        "vlash": "vlash_analytic",
    }
    assert m["vlash_no_offsets"].label == "vlash_analytic"
    assert (m["vlash_simulator"].label, m["vlash_simulator"].variant) == (
        "vlash_simulator",
        "offsets",
    )
    assert (m["rtc_hard"].mode, m["rtc_hard"].rtc_mask, m["rtc"].rtc_mask) == (
        "rtc",
        "hard",
        "soft",
    )


def test_s_sweep_is_pis_grid_for_naive_and_rtc_only():
    assert delays.s_sweep([0, 2, 4]) == [(0, s) for s in range(1, 9)] + [
        (2, s) for s in range(2, 7)
    ] + [(4, 4)]
    pts = delays.grid(["sync", "naive", "rtc_hard", "vlash"], [0, 2, 4], [2], 1, rtc_s_sweep=True)
    assert len(pts) == len(set(pts))
    for name in ("naive", "rtc_hard"):
        got = {(d, k) for n, d, k in pts if n == name}
        assert got == set(delays.s_sweep([0, 2, 4])) | {(1, 2)}
    assert {(d, k) for n, d, k in pts if n == "vlash"} == {(0, 1), (2, 2), (4, 4), (1, 2)}
    assert {d for n, d, _ in pts if n == "sync"} == {0}


def test_checkpoint_layout_keeps_the_shipped_place_for_kinematic_delta_symbolic(tmp_path):
    assert checkpoint_dir(tmp_path, "goalie", "plain") == tmp_path / "goalie-delta-plain"
    assert checkpoint_dir(tmp_path, "goalie", "plain", "absolute") == (
        tmp_path / "goalie-absolute-plain"
    )
    assert checkpoint_dir(tmp_path, "catch", "offsets", "absolute", suite="dynamics") == (
        tmp_path / "dynamics" / "catch-absolute-offsets"
    )
    assert checkpoint_dir(tmp_path, "catch", "plain", observation="image") == (
        tmp_path / "kinematic-image" / "catch-delta-plain"
    )
    with pytest.raises(ValueError, match="valid"):
        checkpoint_dir(tmp_path, "catch", "plain", suite="mujoco")
    with pytest.raises(ValueError, match="valid"):
        delays.Setting("kinematic", "velocity")  # type: ignore[arg-type]


def test_the_rtc_mask_and_bid_norm_reach_the_policy(ckpts):
    cache = delays.PolicyCache(ckpts)
    soft, _ = cache.get("goalie", delays.method("rtc"))
    hard, _ = cache.get("goalie", delays.method("rtc_hard"))
    bid, _ = cache.get("goalie", delays.method("bid"))
    assert (soft.cfg.rtc_mask, hard.cfg.rtc_mask) == ("soft", "hard")
    assert (bid.cfg.rtc_method, bid.cfg.bid_norm) == ("bid", "l2")
    assert soft is not hard  # one policy per RTC setting
    from vlash.runtime.interfaces import RTCGuidance

    obs = {
        "observation.state": np.zeros((2, 2)),
        "observation.environment_state": np.ones((2, soft.cfg.env_dim)),
    }
    prev = np.full((2, 8, 2), 0.5)
    rtc = RTCGuidance(prev_actions=prev, num_valid=8, delay=0, execution_horizon=1)
    for p in (soft, hard):
        p.generator.manual_seed(3)
    # Δ = 0: the hard mask has no frozen prefix, so it is plain sampling; soft still pulls
    hard_out = hard.infer(obs, rtc)
    soft_out = soft.infer(obs, rtc)
    hard.generator.manual_seed(3)
    np.testing.assert_allclose(hard_out, hard.infer(obs), atol=1e-4)
    assert np.abs(soft_out - hard_out).max() > 1e-3


def test_missing_checkpoints_of_a_requested_axis_name_the_training_commands(capsys, ckpts):
    with pytest.raises(SystemExit):
        delays.main(
            ["--tasks", "goalie", "--methods", "naive", "vlash", "--checkpoints", str(ckpts)]
            + ["--suites", "dynamics", "--action-kinds", "delta", "absolute"]
        )
    err = capsys.readouterr().err
    assert "4 checkpoint(s) missing" in err
    for kind in ("", " --action_kind absolute"):  # one command per axis combination
        assert (
            "python -m vlash.bench.delays_train --tasks goalie --variants plain offsets "
            f"--out {ckpts} --disturbance {delays_train.DISTURBANCE} --suite dynamics{kind}\n"
        ) in err + "\n"
    with pytest.raises(SystemExit):
        delays.main(["--tasks", "goalie", "--suites", "wobbly", "--checkpoints", str(ckpts)])
    assert "unknown suite 'wobbly'" in capsys.readouterr().err


def test_a_checkpoint_of_other_demos_is_refused(ckpts, tmp_path):
    """A kinematic checkpoint put where the dynamics suite looks for one, or run at another
    action noise, is refused with the command that trains the right one."""
    shutil.copytree(
        checkpoint_dir(ckpts, "goalie", "plain"),
        checkpoint_dir(tmp_path, "goalie", "plain", suite="dynamics"),
    )
    cache = delays.PolicyCache(tmp_path)
    with pytest.raises(ValueError, match=r"suite 'kinematic' \(sweep: 'dynamics'\)") as e:
        cache.get("goalie", delays.method("naive"), delays.Setting("dynamics"))
    assert "--suite dynamics" in str(e.value)
    noisy = delays.PolicyCache(ckpts, action_noise=0.1)
    with pytest.raises(ValueError, match=r"action_noise 0.0 \(sweep: 0.1\)") as e:
        noisy.get("goalie", delays.method("naive"))
    assert "--action_noise 0.1" in str(e.value)


def test_rows_carry_the_axes_variant_s_and_the_boundary_metrics(ckpts, tmp_path):
    out = tmp_path / "out"
    args = ["--tasks", "goalie", "--n", "4", "--delays", "2", "--horizons", "2", "--jobs", "1"]
    args += ["--methods", "naive", "rtc", "rtc_hard", "vlash", "--rtc-s-sweep"]
    args += ["--checkpoints", str(ckpts), "--out", str(out)]
    assert delays.main(args) == 0
    data = json.loads((out / "delays.json").read_text())
    res = data["results"]
    for r in res:
        assert (r["suite"], r["action_kind"], r["observation"]) == (
            "kinematic",
            "delta",
            "symbolic",
        )
        assert r["variant"] == delays.METHODS[r["method"]].label
        assert r["boundary_jump"] is None or r["boundary_jump"] >= 0
        assert r["jerk_rms"] is None or r["jerk_rms"] >= 0
    goalie = [r for r in res if r["task"] == "goalie"]
    assert {r["variant"] for r in goalie} == {"naive", "rtc_soft", "rtc_hard", "vlash_analytic"}
    for name in ("naive", "rtc_hard"):
        pts = {(r["delay"], r["s"]) for r in goalie if r["method"] == name}
        assert pts == {(1, 2)} | {(2, s) for s in range(2, 7)}
        assert all(r["s"] == r["horizon"] for r in goalie if r["method"] == name)
    assert all(r["s"] is None for r in goalie if r["method"] == "vlash")
    assert all(r["boundary_jump"] > 0 and r["jerk_rms"] > 0 for r in goalie)
    assert data["config"]["suites"] == ["kinematic"] and data["config"]["rtc_s_sweep"]
    assert "goalie/kinematic-delta-symbolic" not in data["config"]["checkpoint_dirs"]
    assert "kinematic-delta-symbolic/goalie/plain" in data["config"]["checkpoint_dirs"]
    header = (out / "delays.csv").read_text().splitlines()[0]
    assert header.startswith("suite,action_kind,observation,task,method,variant,delay,horizon,s")


def test_vlash_simulator_rolls_a_task_copy_forward_and_equals_analytic_on_the_kinematic_arm(
    ckpts,
):
    """Without action noise the kinematic arm does what the actions say (up to its speed
    clip), so the simulator copy and the analytic roll-forward condition on (nearly) the
    same state: the same rollouts."""
    cache = delays.PolicyCache(ckpts)
    rows = [
        delays.evaluate_point("goalie", m, 2, 2, 6, cache) for m in ("vlash", "vlash_simulator")
    ]
    assert [r["variant"] for r in rows] == ["vlash_analytic", "vlash_simulator"]
    assert rows[0]["success_rate"] == rows[1]["success_rate"]
    assert rows[0]["boundary_jump"] == pytest.approx(rows[1]["boundary_jump"], rel=1e-2)


def test_dynamics_absolute_noisy_axis_trains_and_sweeps_end_to_end(tmp_path, capsys):
    """A v2 axis from training to rows: delays_train writes the dynamics / absolute /
    noisy checkpoint under <out>/dynamics, the sweep finds it, runs the env with the same
    action noise, and the rows say which axis they belong to."""
    root = tmp_path / "ckpt"
    train_args = ["--tasks", "goalie", "--variants", "plain", "--out", str(root)]
    train_args += ["--suite", "dynamics", "--action-kind", "absolute", "--action-noise", "0.1"]
    train_args += ["--experts", "2", "--episodes", "8", "--steps", "2", "--width", "16"]
    assert delays_train.main(train_args + ["--channel-hidden", "16", "--batch-size", "16"]) == 0
    path = checkpoint_dir(root, "goalie", "plain", "absolute", suite="dynamics")
    sim = pretrained.read_meta(path).sim_task
    assert (sim.suite, sim.action_kind, sim.action_noise, sim.experts) == (
        "dynamics",
        "absolute",
        0.1,
        2,
    )
    out = tmp_path / "out"
    args = ["--tasks", "goalie", "--methods", "naive", "rtc_hard", "--n", "4", "--delays", "1"]
    args += ["--horizons", "2", "--jobs", "1", "--checkpoints", str(root), "--out", str(out)]
    args += ["--suites", "dynamics", "--action-kinds", "absolute", "--action-noise", "0.1"]
    assert delays.main(args) == 0
    res = json.loads((out / "delays.json").read_text())["results"]
    assert {(r["suite"], r["action_kind"], r["action_noise"]) for r in res} == {
        ("dynamics", "absolute", 0.1)
    }
    assert "dynamics-absolute-symbolic, mean over 1 tasks, panel delay" in capsys.readouterr().out
    # the same checkpoint is refused at another noise level
    with pytest.raises(SystemExit):
        delays.main([*args[:-1], "0.0"])
    assert "action_noise 0.1 (sweep: 0.0)" in capsys.readouterr().err


def test_image_observations_run_the_small_vla_on_rendered_frames(tmp_path, capsys):
    """observation=image: the small VLA checkpoint under <out>/kinematic-image, evaluated on
    rendered frames; BID (which the small VLA does not implement) is left out, and said."""
    from vlash.bench import image_train

    root = tmp_path / "ckpt"
    image_train.train_one("goalie", "plain", root, episodes=8, steps=2, batch_size=8, width=32)
    out = tmp_path / "out"
    args = ["--tasks", "goalie", "--methods", "naive", "bid", "rtc_train", "--n", "4"]
    args += ["--delays", "1", "--horizons", "1", "--jobs", "1", "--checkpoints", str(root)]
    args += ["--out", str(out)]
    assert delays.main([*args, "--observations", "image"]) == 0
    data = json.loads((out / "delays.json").read_text())
    assert data["config"]["skipped"] == {
        "kinematic-delta-image/bid": "a small_vla policy has no rtc_method setting",
        "kinematic-delta-image/rtc_train": (
            "no rtc_train image checkpoints (vlash.bench.image_train trains plain and offsets)"
        ),
    }
    assert {(r["method"], r["observation"]) for r in data["results"]} == {("naive", "image")}
    assert "note: bid is left out of kinematic-delta-image" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # no symbolic checkpoint there: the command trains it
        delays.main([*args, "--observations", "symbolic", "image"])
    assert "python -m vlash.bench.delays_train --tasks goalie --variants plain rtc_train" in (
        capsys.readouterr().err
    )


def test_bid_batches_its_candidates_and_keeps_the_nearest_under_pis_l2(ckpts):
    """The flow mixer draws BID's N candidates as one batch (the observation repeated); the
    chunk it returns is the reference sampler's candidate nearest the previous chunk."""
    import torch

    from vlash.core import flow, rtc
    from vlash.policies.flow_mixer import OBS
    from vlash.runtime.interfaces import RTCGuidance

    policy, _ = delays.PolicyCache(ckpts).get("goalie", delays.method("bid"))
    b, n, cfg = 3, policy.cfg.bid_samples, policy.cfg
    obs = {
        "observation.state": np.random.default_rng(0).normal(size=(b, 2)),
        "observation.environment_state": np.ones((b, cfg.env_dim)),
    }
    guide = RTCGuidance(np.full((b, 8, 2), 0.01), num_valid=8, delay=2, execution_horizon=2)
    policy.generator.manual_seed(11)
    got = policy.infer(obs, guide)
    norm = policy.normalizer
    o = norm.normalize(OBS, policy.obs_vector(obs))
    draws = torch.randn(n * b, 8, 2, generator=torch.Generator().manual_seed(11))
    with torch.no_grad():
        cands = flow.euler_sample(
            lambda x, t: policy.model(x, t, o.repeat(n, 1)), draws, cfg.num_steps
        ).view(n, b, 8, 2)
        target = norm.normalize("action", torch.as_tensor(guide.prev_actions, dtype=torch.float32))
        best = rtc.bid_select(cands, target, torch.as_tensor(rtc.prefix_weights(8, 2, 2)).float())
    np.testing.assert_allclose(got, norm.unnormalize("action", best).double().numpy(), atol=1e-4)


def test_action_noise_is_per_suite(ckpts):
    """Kinematic checkpoints (noise 0) and dynamics ones (PI's 0.1) in one sweep."""
    assert delays.parse_action_noise(["0"]) == {"kinematic": 0.0, "dynamics": 0.0}
    assert delays.parse_action_noise(["0.05", "dynamics=0.1"]) == {
        "kinematic": 0.05,
        "dynamics": 0.1,
    }
    with pytest.raises(ValueError, match="unknown suite"):
        delays.parse_action_noise(["mujoco=0.1"])
    with pytest.raises(ValueError, match="SUITE=NUMBER"):
        delays.parse_action_noise(["dynamics=lots"])
    cache = delays.PolicyCache(ckpts, action_noise={"dynamics": 0.1})
    cache.get("goalie", delays.method("naive"))  # kinematic at noise 0: the tiny checkpoint
    assert "--action_noise 0.1" in cache.train_command(
        "goalie", "plain", delays.Setting("dynamics")
    )
