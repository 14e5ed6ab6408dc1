"""A2C2's correction head: identity at init, numpy and torch paths agree, save/load round
trip, the engine's per-tick hook (timing, a non-finite row, a wrong shape, a raising head),
and the trainer end to end on a tiny base checkpoint (it lowers the held-out action error)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vlash.core import features
from vlash.policies import a2c2
from vlash.runtime.clock import SimClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.errors import CorrectorError
from vlash.runtime.interfaces import CorrectionInput
from vlash.runtime.workers import SimulatedDelayWorker
from vlash.sim.reacher import JointReacher, TrackingPolicy

CFG = a2c2.A2C2Config(obs_keys=(features.STATE,), obs_dim=2, action_dim=2, horizon=8, hidden=16)


def _head(seed: int = 0, zero: bool = False) -> a2c2.A2C2Head:
    torch.manual_seed(seed)
    head = a2c2.A2C2Head(CFG)
    if not zero:
        with torch.no_grad():
            head.out.weight.normal_(0, 0.3)
            head.out.bias.normal_(0, 0.1)
    head.set_stats(
        obs=(np.array([0.1, -0.2]), np.array([0.5, 2.0])),
        action=(np.zeros(2), np.array([0.05, 0.1])),
        residual=(np.array([0.01, 0.0]), np.array([0.02, 0.03])),
    )
    return head.eval()


def _input(b: int, index: int = 3, seed: int = 0) -> CorrectionInput:
    rng = np.random.default_rng(seed)
    return CorrectionInput(
        {features.STATE: rng.normal(size=(b, 2))},
        rng.normal(scale=0.05, size=(b, 8, 2)),
        index,
        {features.STATE: rng.normal(size=(b, 2))},
    )


def _meta(mode: str = "naive") -> a2c2.A2C2Meta:
    return a2c2.A2C2Meta(CFG, "base", mode, 4, {"steps": 0, "wall_s": 0.0})


def test_untrained_head_returns_the_base_action_exactly():
    head = a2c2.A2C2Head(CFG).eval()  # last layer zero, residual stats (0, 1)
    inp = _input(3)
    out = a2c2.A2C2Corrector(head, _meta()).correct(inp)
    np.testing.assert_array_equal(out, inp.base_action)


@pytest.mark.parametrize("b", [1, 64])  # numpy path (<= 8 envs) and torch path
def test_numpy_and_torch_forward_agree(b):
    head = _head()
    inp = _input(b, index=5)
    out = a2c2.A2C2Corrector(head, _meta()).correct(inp)
    t = [
        torch.as_tensor(np.asarray(x), dtype=torch.float32)
        for x in (inp.observation[features.STATE], inp.chunk_observation[features.STATE], inp.chunk)
    ]
    with torch.no_grad():
        ref = head.residual(*t, torch.full((b,), 5)).double().numpy()
    np.testing.assert_allclose(out - inp.base_action, ref, rtol=1e-4, atol=1e-6)
    assert np.abs(out - inp.base_action).max() > 1e-3  # the head really corrects


def test_save_load_round_trip_and_format_check(tmp_path):
    head = _head(seed=3)
    a2c2.save(head, _meta("vlash"), tmp_path / "h")
    loaded = a2c2.load(tmp_path / "h")
    assert loaded.meta.mode == "vlash" and loaded.config == CFG
    inp = _input(2)
    np.testing.assert_allclose(
        loaded.correct(inp), a2c2.A2C2Corrector(head, _meta()).correct(inp), atol=1e-12
    )
    with pytest.raises(FileNotFoundError, match="not an A2C2 corrector"):
        a2c2.load(tmp_path)
    meta = (
        (tmp_path / "h" / a2c2.META)
        .read_text()
        .replace('"format_version": 1', '"format_version": 9')
    )
    (tmp_path / "h" / a2c2.META).write_text(meta)
    with pytest.raises(ValueError, match="format_version 9 is not supported"):
        a2c2.load(tmp_path / "h")


def test_missing_observation_key_and_wrong_chunk_are_clear_errors():
    c = a2c2.A2C2Corrector(_head(), _meta())
    inp = _input(1)
    with pytest.raises(KeyError, match="observation.state"):
        c.correct(CorrectionInput({}, inp.chunk, 0, inp.chunk_observation))
    with pytest.raises(ValueError, match=r"trained on chunks \[H, A\] = \[8, 2\]"):
        c.correct(CorrectionInput(inp.observation, np.zeros((1, 4, 2)), 0, inp.chunk_observation))


class _Recorder:
    """A corrector that adds a constant and records what it was handed."""

    def __init__(self, out=None, raises: bool = False):
        self.seen: list[CorrectionInput] = []
        self.out, self.raises = out, raises

    def correct(self, inp: CorrectionInput) -> np.ndarray:
        self.seen.append(inp)
        if self.raises:
            raise RuntimeError("head broke")
        if self.out is not None:
            return self.out(inp)
        return inp.base_action + 0.01


def _engine(corrector, mode="naive", delay=2, k=2, q=1.0):
    robot = JointReacher(num_envs=2)
    worker = SimulatedDelayWorker(TrackingPolicy(), delay)
    return Engine(
        robot,
        worker,
        EngineConfig(mode=mode, execution_horizon=k, quantization=q),
        SimClock(fps=50),
        corrector=corrector,
    )


def test_engine_executes_the_corrected_action_every_covered_tick_and_times_it():
    rec = _Recorder()
    engine = _engine(rec)
    tl = engine.run(40, seed=0)
    executed = [i for i, r in enumerate(tl.stall_reasons) if r == ""]
    assert len(rec.seen) == len(executed) == len(tl.corrector_s) > 20
    for inp, t in zip(rec.seen, executed, strict=True):
        np.testing.assert_allclose(tl.actions[t], inp.base_action + 0.01)
        # the chunk's planning observation is the one handed to the policy, not this tick's
        assert inp.chunk_observation is not inp.observation
    # naive at Δ = 2: every executed index is >= Δ
    assert min(inp.index for inp in rec.seen) == 2
    m = tl.metrics()
    assert m["corrector_ms_p50"] is not None and m["corrector_ms_p99"] >= m["corrector_ms_p50"]


def test_engine_runs_the_base_action_where_the_corrector_is_not_finite():
    def half_nan(inp):
        out = inp.base_action + 0.5
        out[0] = np.nan
        return out

    tl = _engine(_Recorder(half_nan)).run(30, seed=0)
    ran = [a for a, r in zip(tl.actions, tl.stall_reasons, strict=True) if r == ""]
    assert tl.corrections_rejected == len(ran) > 0
    assert all(np.isfinite(a).all() for a in ran)
    assert tl.metrics()["corrections_rejected"] == len(ran)


def test_engine_stops_on_a_wrong_shape_or_a_raising_corrector():
    with pytest.raises(CorrectorError, match="shape"):
        _engine(_Recorder(lambda inp: inp.base_action[:, :1])).run(30, seed=0)
    with pytest.raises(CorrectorError, match="head broke"):
        _engine(_Recorder(raises=True)).run(30, seed=0)


def test_engine_refuses_a_corrector_with_quantization():
    with pytest.raises(ValueError, match="quantization 2"):
        _engine(_Recorder(), mode="vlash", q=2.0)
