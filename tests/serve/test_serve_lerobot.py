"""`vlash serve` on a plain LeRobot pretrained dir (no vlash.json): loaded by `vlash run`'s
own code, with the action space `vlash run` gives such a dir, and served over the wire."""

from __future__ import annotations

import time

import numpy as np

from tests.policies.tiny_lerobot import IMAGE_KEY, write_checkpoint
from vlash.policies import pretrained
from vlash.runtime import wire
from vlash.runtime.adapters import LeRobotRobot
from vlash.runtime.interfaces import InferenceRequest
from vlash.runtime.remote import RemoteWorker
from vlash.runtime.server import PolicyServer
from vlash.serve import command


def test_a_lerobot_dir_is_served_with_vlash_runs_default_action_space(tmp_path):
    ckpt = write_checkpoint("smolvla", tmp_path)
    assert not pretrained.is_checkpoint(str(ckpt))
    policy, meta = command.load(command.ServePolicyConfig(path=str(ckpt), num_threads=1))
    names = ["shoulder.pos", "elbow.pos"]  # a LeRobot arm: state and action share names
    expected = LeRobotRobot.default_action_space(names, names)
    assert meta["policy_type"] == "smolvla" and meta["trained_offsets"] is None
    assert meta["action_space"] == wire.action_space_to_json(expected)
    assert IMAGE_KEY in meta["config"]["input_features"]
    srv = PolicyServer(policy, meta).start()
    worker = RemoteWorker(f"127.0.0.1:{srv.port}")
    try:
        assert worker.spec.action_space == expected and worker.spec.horizon == meta["horizon"]
        obs = {
            "observation.state": np.zeros((1, 2), np.float32),
            IMAGE_KEY: np.zeros((1, 32, 32, 3), np.uint8),
            "task": ["pick"],
        }
        worker.submit(InferenceRequest(0, 0, obs))
        deadline, got = time.monotonic() + 60, []
        while not got and time.monotonic() < deadline:
            got = worker.poll(0.05)
        assert got and got[0].error is None
        assert np.asarray(got[0].chunk).shape == (1, meta["horizon"], 2)
    finally:
        worker.close()
        srv.stop()
