"""`vlash.bench.image_offsets`: the frame-vs-offset-state diagnostic of the image policies
(tiny checkpoints; the measured numbers are in docs/results/image_offsets.json)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vlash.bench import image_offsets, image_train

TINY = dict(episodes=4, steps=3, width=16, depth=1, log_every=0)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    out = tmp_path_factory.mktemp("image_offsets")
    for v in image_offsets.VARIANTS:
        image_train.train_one("goalie", v, out, **TINY)
    return out


def test_the_replay_retraces_the_rollout_and_redraws_only_the_arm():
    ep = image_offsets.record("goalie", 4, (0, 2), seed=5, disturbance=0.25)
    assert set(ep.synced) == {2}
    moved = np.abs(ep.state[:, 2:] - ep.state[:, :-2]).max(-1) > 1e-3  # [B, T-2]
    differs = (ep.synced[2][:, :-2] != ep.frame[:, :-2]).any((-1, -2, -3))
    assert moved.any() and np.array_equal(differs[moved], np.ones(moved.sum(), bool))
    assert not differs[~moved & (np.arange(moved.shape[1]) < ep.length[:, None] - 2)].any()


def test_the_cli_measures_every_condition_and_they_coincide_at_delta_0(root, tmp_path, capsys):
    out = tmp_path / "io.json"
    argv = [f"--checkpoints={root}", "--task=goalie", "--envs=4", "--samples_per_env=2",
            "--delays=0,2", f"--json={out}"]  # fmt: skip
    assert image_offsets.main(argv) == 0
    payload = json.loads(out.read_text())
    rows = {(r["variant"], r["delta"]): r for r in payload["results"]}
    assert set(rows) == {(v, d) for v in image_offsets.VARIANTS for d in (0, 2)}
    for v in image_offsets.VARIANTS:
        zero = rows[(v, 0)]
        assert zero["stale"] == zero["synced"] == zero["fresh"] > 0  # same input, same noise
        assert zero["arm_px"] == 0 and rows[(v, 2)]["arm_px"] > 0
        assert rows[(v, 2)]["stale"] != rows[(v, 2)]["fresh"]
    assert "arm cost" in capsys.readouterr().out


def test_without_checkpoints_it_says_so():
    with pytest.raises(SystemExit) as e:
        image_offsets.main([])
    assert e.value.code == 2
