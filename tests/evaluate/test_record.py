"""`vlash.evaluate.record`: the env's own rate, a user success function, and failures that
say why (early, not after 20 rollouts per episode asked for)."""

from __future__ import annotations

import pytest

from tests.evaluate.test_gym_eval import make_mute
from tests.fixtures.scaled_reach import ScriptedExpert, make
from vlash.evaluate.record import EARLY_TRIES, record


def test_fps_comes_from_the_env_and_a_success_function_is_used(tmp_path):
    ds = record(make, ScriptedExpert(), "local/a", root=tmp_path / "a", episodes=1, max_steps=60)
    assert ds.fps == 20  # the fixture's metadata["render_fps"], not a default
    ds = record(
        make_mute, ScriptedExpert(), "local/b", root=tmp_path / "b", episodes=2, fps=20,
        max_steps=5, success_fn=lambda info: True,
    )  # fmt: skip
    assert ds.num_episodes == 2


def test_no_success_signal_fails_after_one_episode_with_the_reason(tmp_path):
    with pytest.raises(RuntimeError, match=r"no info\['is_success'\].*success_fn"):
        record(make_mute, ScriptedExpert(), "local/c", root=tmp_path / "c", episodes=300, fps=20)


def test_an_expert_that_never_succeeds_stops_early_and_says_how_episodes_ended(tmp_path):
    with pytest.raises(RuntimeError) as err:
        record(
            make, ScriptedExpert(), "local/d", root=tmp_path / "d", episodes=300, max_steps=2
        )  # 2 steps cannot reach the target
    msg = str(err.value)
    assert msg.startswith(f"0 of 300 episodes after {EARLY_TRIES} tries")
    assert f"{EARLY_TRIES} ran 2 steps" in msg and "max_steps=2" in msg


def test_an_env_without_a_rate_needs_fps(tmp_path):
    def no_rate():
        env = make()
        env.metadata = {"render_modes": []}
        return env

    with pytest.raises(ValueError, match="render_fps.*pass fps="):
        record(no_rate, ScriptedExpert(), "local/e", root=tmp_path / "e", episodes=1)
