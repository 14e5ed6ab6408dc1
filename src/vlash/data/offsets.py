"""Offset datasets: (o_t, s_t+d, a_t+d : t+d+H) samples for VLASH fine-tuning.

For sample t the observation (images, task) is the one at t, while the state and the
action chunk are taken d steps later on the same episode::

    frames   t    t+1   ...  t+d   t+d+1  ...  t+d+H-1
    images   o_t
    state                    s_t+d            (or a_t+d-1 when actions are absolute)
    actions                  a_t+d  ....       a_t+d+H-1   (padded past the episode end)

Single-offset mode draws d ~ U{0..Delta_max} per sample (d = 0 is plain fine-tuning);
shared-observation mode returns all Delta_max+1 branches for one o_t, to be packed by
`vlash.core.packing`. State and action reads are one fancy index over column tensors held
in memory; images come from the frame source at t only. `OffsetDataset.batch` reads a whole
batch at once (one fancy index per column for in-memory sources), the trainer's fast path.

Training-time RTC (`vlash.core.rtc_train`, `max_prefix > 0`): each sample (each branch in
shared mode) also gets a prefix length p, drawn from the configured delay distribution
(its own RNG stream, so the offsets are the same draws as without it), returned under
``prefix_len``: the first p actions of the chunk are given to the model clean and carry no
loss. With VLASH offsets (max_offset > 0) the offset d and the prefix p are independent:
(o_t, s_t+d, a_t+d : t+d+H, first p clean). With `state_offset_from_prefix` they are one
and the same, and the chunk starts at the observation (the sample of mode
vlash_rtc_train: the state after the p committed actions, the chunk that contains them)::

    frames   t    ...  t+p   ...  t+H-1
    images   o_t
    state               s_t+p
    actions  a_t  ...  a_t+p ...  a_t+H-1     (a_t .. a_t+p-1: the clean prefix, no loss)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
import torch

from vlash.core import features as _features
from vlash.core import rtc_train as _rtc_train

IS_PAD = "action_is_pad"
OFFSET = "offset"
BRANCH_VALID = "branch_valid"
PREFIX_LEN = _rtc_train.PREFIX_LEN
"""Training-time RTC: how many leading actions of the chunk are the clean prefix."""


@dataclass(frozen=True)
class OffsetConfig:
    """max_offset: Delta_max (inclusive). horizon: H. shared_observation: return all branches.
    state_from: "state" reads s_t+d from the state column; "action" uses a_t+d-1 for d >= 1
    (absolute actions whose recorded state lags the command) and the state column for d = 0.
    state_source: per state dim, the action dim that drives it (`ActionSpace.state_source`;
    empty: state i <- action i). Under state_from="action" a dim driven by none (a gripper's
    measured closure) keeps its value at the observation, s_t, as the engine's roll-forward
    keeps the measured value.
    max_prefix / prefix_distribution / prefix_decay: training-time RTC's prefix length
    p ~ `rtc_train.sample_delays` over {0..max_prefix} (0: off, no ``prefix_len``).
    state_offset_from_prefix: the offset is the prefix length (d = p) and the chunk starts
    at t (vlash_rtc_train's sample); needs max_offset == max_prefix."""

    max_offset: int = 3
    horizon: int = 50
    shared_observation: bool = False
    state_from: Literal["state", "action"] = "state"
    state_source: tuple[int | None, ...] = ()
    max_prefix: int = 0
    prefix_distribution: _rtc_train.DelayDistribution = "uniform"
    prefix_decay: float = 1.0
    state_offset_from_prefix: bool = False

    def __post_init__(self) -> None:
        if self.max_offset < 0 or self.horizon < 1:
            raise ValueError(f"need max_offset >= 0 and horizon >= 1, got {self}")
        if self.state_from not in ("state", "action"):
            raise ValueError(f"state_from must be 'state' or 'action', got {self.state_from!r}")
        _rtc_train.check_max_delay(self.max_prefix, self.horizon)
        _rtc_train.delay_probabilities(
            self.max_prefix, self.prefix_distribution, self.prefix_decay
        )  # validates the distribution
        if self.state_offset_from_prefix and (
            self.max_prefix == 0 or self.max_offset != self.max_prefix
        ):
            raise ValueError(
                "state_offset_from_prefix: the state offset is the prefix length, so it "
                f"needs max_offset == max_prefix > 0, got max_offset={self.max_offset}, "
                f"max_prefix={self.max_prefix}"
            )

    @property
    def num_branches(self) -> int:
        return self.max_offset + 1


@dataclass(frozen=True)
class OffsetIndices:
    """Row indices for a batch of (t, d) pairs; all arrays share the leading shape of d."""

    state_row: np.ndarray  # row to read the state from
    state_from_action: np.ndarray  # bool: read that row of the action column instead
    action_rows: np.ndarray  # [..., H]
    action_is_pad: np.ndarray  # [..., H]
    branch_valid: np.ndarray  # t + d is inside the episode


def offset_indices(
    t: np.ndarray,
    delta: np.ndarray,
    episode_end: np.ndarray,
    horizon: int,
    state_from: Literal["state", "action"] = "state",
    chunk_delta: np.ndarray | None = None,
) -> OffsetIndices:
    """Index arithmetic, vectorized. t, episode_end: global frame rows (end exclusive), shape
    [M]; delta: [M] or [M, N]. Rows past the episode end repeat its last frame (as LeRobot
    does) and are flagged as padding; a branch whose t + d is past the end is invalid.
    chunk_delta (same shape as delta; default: delta): where the chunk starts, t + chunk_delta
    (0 for vlash_rtc_train's sample, whose chunk starts at the observation)."""
    t = np.asarray(t, dtype=np.int64)
    end = np.asarray(episode_end, dtype=np.int64)
    delta = np.asarray(delta, dtype=np.int64)
    chunk = delta if chunk_delta is None else np.asarray(chunk_delta, dtype=np.int64)
    if delta.ndim == 2:
        t, end = t[:, None], end[:, None]
    last = end - 1
    start = t + delta
    valid = start <= last
    if state_from == "action":
        from_action = delta >= 1
        state_row = np.where(from_action, np.minimum(start - 1, last), np.minimum(start, last))
    else:
        from_action = np.zeros(delta.shape, dtype=bool)
        state_row = np.minimum(start, last)
    rows = (t + chunk)[..., None] + np.arange(horizon)
    is_pad = rows > last[..., None]
    rows = np.minimum(rows, last[..., None])
    return OffsetIndices(state_row, from_action, rows, is_pad, valid)


class FrameSource(Protocol):
    """What an offset dataset reads from: state/action columns in memory, per-frame observations."""

    @property
    def state(self) -> torch.Tensor: ...  # [F, S]

    @property
    def action(self) -> torch.Tensor: ...  # [F, A]

    @property
    def episode_bounds(self) -> tuple[np.ndarray, np.ndarray]: ...  # starts, ends (exclusive)

    @property
    def low_dim(self) -> Mapping[str, torch.Tensor]: ...  # other vector columns, name -> [F, D]

    def observation(self, row: int) -> dict[str, Any]: ...  # images + task at one frame

    def observations(self, rows: np.ndarray) -> dict[str, Any]: ...  # collated, rows [M]

    def stats(self) -> dict[str, dict[str, np.ndarray]]: ...


@dataclass(frozen=True)
class Trajectory:
    """One in-memory episode. images: name -> [T, C, H, W] (or any per-frame array).
    observation: other per-frame observation vectors, name -> [T, D] (e.g.
    ``observation.environment_state``); like images they are read at t, not t + d."""

    state: np.ndarray
    action: np.ndarray
    task: str = ""
    images: Mapping[str, np.ndarray] = field(default_factory=dict)
    observation: Mapping[str, np.ndarray] = field(default_factory=dict)


def _bounds_from_lengths(lengths: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    ends = np.cumsum(np.asarray(lengths, dtype=np.int64))
    return ends - np.asarray(lengths, dtype=np.int64), ends


QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
"""The quantiles LeRobot (0.6) stores per feature; its QUANTILES normalization reads q01/q99,
QUANTILE10 reads q10/q90 (`lerobot.processor.normalize_processor`)."""
STAT_KEYS = ("mean", "std", "min", "max", *QUANTILES)


def column_stats(x: torch.Tensor) -> dict[str, np.ndarray]:
    """mean/std/min/max and the quantiles q01..q99 of a [F, D] column (the statistics LeRobot
    stores, so every LeRobot normalization mode finds what it reads)."""
    a = x.double().numpy()
    out = {"mean": a.mean(0), "std": a.std(0), "min": a.min(0), "max": a.max(0)}
    for key, q in QUANTILES.items():
        out[key] = np.quantile(a, q, axis=0)
    return out


class _ColumnSource:
    """State/action columns held in memory as tensors, with episode (start, end) rows."""

    _state: torch.Tensor
    _action: torch.Tensor
    _bounds: tuple[np.ndarray, np.ndarray]
    _low_dim: dict[str, torch.Tensor]

    @property
    def state(self) -> torch.Tensor:
        return self._state

    @property
    def action(self) -> torch.Tensor:
        return self._action

    @property
    def episode_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._bounds

    @property
    def low_dim(self) -> Mapping[str, torch.Tensor]:
        return self._low_dim


class TrajectorySource(_ColumnSource):
    """Frame source over in-memory trajectories (tests, benchmarks, simulated data)."""

    def __init__(self, trajectories: Sequence[Trajectory]):
        if not trajectories:
            raise ValueError("no trajectories")
        for i, tr in enumerate(trajectories):
            if tr.state is None:
                raise ValueError(f"trajectory {i} has no '{_features.STATE}'")
            if len(tr.state) != len(tr.action):
                raise ValueError(
                    f"trajectory {i}: {len(tr.state)} states vs {len(tr.action)} actions"
                )
        self._state = torch.as_tensor(
            np.concatenate([t.state for t in trajectories]), dtype=torch.float32
        )
        self._action = torch.as_tensor(
            np.concatenate([t.action for t in trajectories]), dtype=torch.float32
        )
        self._bounds = _bounds_from_lengths([len(t.state) for t in trajectories])
        names = sorted(trajectories[0].images)
        self._images = {
            n: torch.as_tensor(np.concatenate([np.asarray(t.images[n]) for t in trajectories]))
            for n in names
        }
        self._low_dim = {
            n: torch.as_tensor(
                np.concatenate([np.asarray(t.observation[n]) for t in trajectories]),
                dtype=torch.float32,
            )
            for n in sorted(trajectories[0].observation)
        }
        self._tasks = [t.task for t in trajectories]
        self._episode_of_row = np.repeat(
            np.arange(len(trajectories)), np.diff(np.r_[0, self._bounds[1]])
        )

    def observation(self, row: int) -> dict[str, Any]:
        obs: dict[str, Any] = {n: im[row] for n, im in self._images.items()}
        obs.update({n: col[row] for n, col in self._low_dim.items()})
        obs[_features.TASK] = self._tasks[int(self._episode_of_row[row])]
        return obs

    def observations(self, rows: np.ndarray) -> dict[str, Any]:
        """`observation` of each row, collated: one fancy index per column."""
        index = torch.as_tensor(np.asarray(rows, dtype=np.int64))
        obs: dict[str, Any] = {n: im[index] for n, im in self._images.items()}
        obs.update({n: col[index] for n, col in self._low_dim.items()})
        obs[_features.TASK] = [self._tasks[int(e)] for e in self._episode_of_row[rows]]
        return obs

    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        return {
            _features.STATE: column_stats(self._state),
            _features.ACTION: column_stats(self._action),
        }


class LeRobotSource(_ColumnSource):
    """Frame source over a LeRobotDataset v3.0. State and action columns (and the environment
    state, when the dataset has one) are read once into tensors; images and the task come
    from LeRobot's own `__getitem__` at frame t."""

    def __init__(
        self, dataset: Any, state_key: str = _features.STATE, action_key: str = _features.ACTION
    ):
        feats = dataset.features
        for key in (state_key, action_key):
            if key not in feats:
                raise ValueError(
                    f"dataset {getattr(dataset, 'repo_id', '?')} has no '{key}' feature; "
                    f"available: {sorted(feats)}"
                )
        self.dataset = dataset
        self._state_key, self._action_key = state_key, action_key
        hf = dataset.hf_dataset.with_format("torch")
        extra = [
            k for k in (_features.ENV_STATE,) if k in feats and k not in (state_key, action_key)
        ]
        cols = hf.select_columns([state_key, action_key, *extra, "episode_index"])[:]  # one read
        self._state = cols[state_key].to(torch.float32).reshape(len(hf), -1)
        self._action = cols[action_key].to(torch.float32).reshape(len(hf), -1)
        self._low_dim = {k: cols[k].to(torch.float32).reshape(len(hf), -1) for k in extra}
        ep = cols["episode_index"].numpy().reshape(-1)
        change = np.flatnonzero(np.diff(ep)) + 1
        starts = np.r_[0, change].astype(np.int64)
        ends = np.r_[change, len(ep)].astype(np.int64)
        self._bounds = (starts, ends)

    @classmethod
    def from_repo(cls, repo_id: str, root: str | None = None, **kwargs: Any) -> LeRobotSource:
        """Load with LeRobot's own code (local root, or the hub cache)."""
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        return cls(LeRobotDataset(repo_id, root=root, **kwargs))

    def observation(self, row: int) -> dict[str, Any]:
        item = self.dataset[row]
        skip = {self._state_key, self._action_key}
        return {k: v for k, v in item.items() if k not in skip and not k.endswith("_is_pad")}

    def observations(self, rows: np.ndarray) -> dict[str, Any]:
        """LeRobot decodes frames one by one: per-row reads, collated."""
        return torch.utils.data.default_collate([self.observation(int(r)) for r in rows])

    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        """The dataset's own statistics where it has them (LeRobot's, quantiles included);
        a statistic it lacks (older datasets have no quantiles) is computed from the column."""
        stats = getattr(self.dataset.meta, "stats", None) or {}
        out = {}
        for key, col in ((_features.STATE, self._state_key), (_features.ACTION, self._action_key)):
            s = stats.get(col) or {}
            have = {k: np.asarray(s[k], dtype=np.float64) for k in STAT_KEYS if k in s}
            if len(have) < len(STAT_KEYS):
                computed = column_stats(self._state if key == _features.STATE else self._action)
                have = {**computed, **have}
            out[key] = have
        return out


class OffsetDataset(torch.utils.data.Dataset):
    """Map-style dataset of offset samples (one per frame). Each epoch's offsets are drawn at
    once from an RNG seeded by (seed, epoch), one per frame, so a resumed run sees the same
    samples; call `set_epoch` each epoch for fresh offsets."""

    def __init__(self, source: FrameSource, config: OffsetConfig, seed: int = 0):
        self.source, self.config, self.seed = source, config, seed
        self.epoch = 0
        starts, ends = source.episode_bounds
        shortest = int((ends - starts).min())
        if config.max_offset >= shortest:
            raise ValueError(
                f"max_offset={config.max_offset} must be smaller than the shortest episode "
                f"({shortest} frames)"
            )
        state_dim, action_dim = source.state.shape[1], source.action.shape[1]
        if config.state_source:
            if len(config.state_source) != state_dim:
                raise ValueError(
                    f"state_source has {len(config.state_source)} entries, the state has "
                    f"{state_dim} dims"
                )
            bad = [s for s in config.state_source if s is not None and not 0 <= s < action_dim]
            if bad:
                raise ValueError(f"state_source {bad} outside the action dims [0, {action_dim})")
        elif config.state_from == "action" and state_dim != action_dim:
            raise ValueError(
                f"state_from='action' needs state and action in the same space (or a "
                f"state_source), but state dim {state_dim} != action dim {action_dim}"
            )
        source_map = config.state_source or tuple(range(state_dim))
        driven = [j for j, s in enumerate(source_map) if s is not None]
        self._driven = torch.as_tensor(driven, dtype=torch.long)
        self._driven_by = torch.as_tensor([source_map[j] for j in driven], dtype=torch.long)
        self._all_driven = len(driven) == state_dim and list(source_map) == list(range(state_dim))
        self._episode_end = np.repeat(ends, ends - starts)
        self._offsets: tuple[int, np.ndarray] | None = None
        self._prefixes: tuple[int, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self._episode_end)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def epoch_offsets(self) -> np.ndarray:
        """The offset d of every frame in the current epoch, [len(self)]."""
        if self._offsets is None or self._offsets[0] != self.epoch:
            rng = np.random.default_rng((self.seed, self.epoch))
            self._offsets = (self.epoch, rng.integers(0, self.config.max_offset + 1, len(self)))
        return self._offsets[1]

    def draw_offset(self, index: int) -> int:
        if self.config.state_offset_from_prefix and not self.config.shared_observation:
            return int(self.epoch_prefixes()[index])
        return int(self.epoch_offsets()[index])

    def epoch_prefixes(self) -> np.ndarray:
        """Training-time RTC: the prefix length p of every frame in the current epoch,
        [len(self)] ([len(self), N] in shared mode: one per branch), from an RNG seeded by
        (seed, epoch, 1), apart from the offsets' stream."""
        cfg = self.config
        if self._prefixes is None or self._prefixes[0] != self.epoch:
            rng = np.random.default_rng((self.seed, self.epoch, 1))
            shape = (len(self), cfg.num_branches) if cfg.shared_observation else (len(self),)
            p = _rtc_train.sample_delays(
                rng, shape, cfg.max_prefix, cfg.prefix_distribution, cfg.prefix_decay
            )
            self._prefixes = (self.epoch, p)
        return self._prefixes[1]

    def _deltas(self, index: np.ndarray) -> np.ndarray:
        if self.config.shared_observation:
            return np.tile(np.arange(self.config.num_branches), (len(index), 1))
        if self.config.state_offset_from_prefix:
            return self.epoch_prefixes()[index]
        return self.epoch_offsets()[index]

    def _prefix_lens(self, index: np.ndarray, delta: np.ndarray) -> np.ndarray | None:
        """The prefix length of each (sample, branch) of `delta`, None when max_prefix = 0."""
        if self.config.max_prefix == 0:
            return None
        if self.config.state_offset_from_prefix:
            return delta
        return self.epoch_prefixes()[index]

    def read(
        self, t: np.ndarray, delta: np.ndarray, prefix_len: np.ndarray | None = None
    ) -> dict[str, torch.Tensor]:
        """State, chunk, padding and validity for frames t [M] and offsets [M] or [M, N];
        with `prefix_len` (same shape; training-time RTC) also ``prefix_len``, and under
        `state_offset_from_prefix` the chunk starts at t."""
        chunk = np.zeros_like(delta) if self.config.state_offset_from_prefix else None
        idx = offset_indices(
            t,
            delta,
            self._episode_end[np.asarray(t)],
            self.config.horizon,
            self.config.state_from,
            chunk_delta=chunk,
        )
        row = torch.as_tensor(idx.state_row)
        state = self.source.state[row]
        if idx.state_from_action.any():
            use = torch.as_tensor(idx.state_from_action)[..., None]
            if self._all_driven:
                state = torch.where(use, self.source.action[row], state)
            else:
                # undriven dims: the value at the observation (t), driven ones: the command
                t_col = np.asarray(t).reshape(-1, *([1] * (np.ndim(delta) - 1)))
                t_rows = torch.as_tensor(np.broadcast_to(t_col, np.shape(delta)).copy())
                rolled = self.source.state[t_rows].clone()
                rolled[..., self._driven] = self.source.action[row][..., self._driven_by]
                state = torch.where(use, rolled, state)
        out = {
            _features.STATE: state,
            _features.ACTION: self.source.action[torch.as_tensor(idx.action_rows)],
            IS_PAD: torch.as_tensor(idx.action_is_pad),
            BRANCH_VALID: torch.as_tensor(idx.branch_valid),
            OFFSET: torch.as_tensor(delta, dtype=torch.long),
        }
        if prefix_len is not None:
            out[PREFIX_LEN] = torch.as_tensor(np.asarray(prefix_len), dtype=torch.long)
        return out

    def _read(self, index: np.ndarray) -> dict[str, torch.Tensor]:
        delta = self._deltas(index)
        return self.read(index, delta, self._prefix_lens(index, delta))

    def __getitem__(self, index: int) -> dict[str, Any]:
        rows = np.array([index])
        out = {k: v[0] for k, v in self._read(rows).items()}
        out.update(self.source.observation(index))
        return out

    def batch(self, index: np.ndarray) -> dict[str, Any]:
        """The samples at `index` [M], collated: equal to `default_collate` of `self[i]` for
        each i, but read with one fancy index per column (for in-memory sources)."""
        index = np.asarray(index, dtype=np.int64)
        out: dict[str, Any] = dict(self._read(index))
        out.update(self.source.observations(index))
        return out

    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        """Normalization statistics of state and action (saved with checkpoints)."""
        return self.source.stats()
