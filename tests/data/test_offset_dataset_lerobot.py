"""Offset datasets over a tiny LeRobotDataset v3.0 built offline."""

import numpy as np
import pytest
import torch

from vlash.core import features
from vlash.data import offsets

pytest.importorskip("lerobot")
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

FPS = 10
LENGTHS = (6, 5)


def _features(with_state: bool = True) -> dict:
    f = {
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        "observation.images.cam": {
            "dtype": "image",
            "shape": (4, 4, 3),
            "names": ["height", "width", "channels"],
        },
    }
    if with_state:
        f["observation.state"] = {"dtype": "float32", "shape": (2,), "names": None}
    return f


def _build(root, with_state: bool = True) -> LeRobotDataset:
    ds = LeRobotDataset.create(
        "local/tiny", fps=FPS, features=_features(with_state), root=root, use_videos=False
    )
    for ep, n in enumerate(LENGTHS):
        for t in range(n):
            frame = {
                "action": np.array([10 * ep + t + 0.5, ep], np.float32),
                "observation.images.cam": np.full((4, 4, 3), 20 * ep + t, np.uint8),
                "task": f"task {ep}",
            }
            if with_state:
                frame["observation.state"] = np.array([10 * ep + t, ep], np.float32)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset("local/tiny", root=root)


@pytest.fixture(scope="module")
def lerobot_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("lr") / "tiny"
    _build(root)
    return root


def test_shared_observation_over_lerobot(lerobot_root):
    src = offsets.LeRobotSource.from_repo("local/tiny", root=str(lerobot_root))
    assert [e.tolist() for e in src.episode_bounds] == [[0, 6], [6, 11]]
    ds = offsets.OffsetDataset(
        src, offsets.OffsetConfig(max_offset=2, horizon=3, shared_observation=True)
    )
    s = ds[8]  # episode 1, t = 2 (last frame is row 10)
    assert s[features.TASK] == "task 1"
    assert s[features.STATE][:, 0].tolist() == [12, 13, 14]
    assert s[features.ACTION][:, :, 0].tolist() == [
        [12.5, 13.5, 14.5],
        [13.5, 14.5, 14.5],
        [14.5, 14.5, 14.5],
    ]
    assert s[offsets.IS_PAD].tolist() == [[False] * 3, [False, False, True], [False, True, True]]
    img = s["observation.images.cam"]
    assert img.shape == (3, 4, 4) and abs(img.max().item() * 255 - 22) < 1e-3
    stats = ds.stats()
    assert np.allclose(stats[features.STATE]["mean"], src.state.double().mean(0).numpy())


def test_delta_zero_equals_lerobot_delta_timestamps(lerobot_root):
    h = 4
    ref = LeRobotDataset(
        "local/tiny",
        root=str(lerobot_root),
        delta_timestamps={"action": [k / FPS for k in range(h)]},
    )
    ds = offsets.OffsetDataset(
        offsets.LeRobotSource(ref), offsets.OffsetConfig(max_offset=0, horizon=h)
    )
    for i in range(len(ds)):
        a, b = ds[i], ref[i]
        assert torch.equal(a[features.ACTION], b["action"])
        assert torch.equal(a[offsets.IS_PAD], b["action_is_pad"])
        assert torch.equal(a[features.STATE], b["observation.state"])
        assert torch.equal(a["observation.images.cam"], b["observation.images.cam"])


def test_missing_state_key_is_a_clear_error(tmp_path):
    ds = _build(tmp_path / "nostate", with_state=False)
    with pytest.raises(ValueError, match="no 'observation.state'"):
        offsets.LeRobotSource(ds)


def test_max_offset_too_large_for_lerobot_episodes(lerobot_root):
    src = offsets.LeRobotSource.from_repo("local/tiny", root=str(lerobot_root))
    with pytest.raises(ValueError, match="shortest episode"):
        offsets.OffsetDataset(src, offsets.OffsetConfig(max_offset=5, horizon=2))


def test_stats_carry_lerobots_quantiles(lerobot_root):
    """LeRobot's QUANTILES / QUANTILE10 normalizations read q01/q99 and q10/q90: the source
    hands over the dataset's own statistics, quantiles included."""
    src = offsets.LeRobotSource.from_repo("local/tiny", root=str(lerobot_root))
    stats = src.stats()
    meta = src.dataset.meta.stats
    for key in (features.STATE, features.ACTION):
        assert set(offsets.STAT_KEYS) <= set(stats[key])
        for k in ("q01", "q10", "q50", "q90", "q99", "mean"):
            np.testing.assert_allclose(stats[key][k], np.asarray(meta[key][k], dtype=np.float64))


def test_missing_quantiles_are_computed_from_the_column(lerobot_root):
    src = offsets.LeRobotSource.from_repo("local/tiny", root=str(lerobot_root))
    src.dataset.meta.stats = {
        k: {s: v for s, v in d.items() if not s.startswith("q")}
        for k, d in src.dataset.meta.stats.items()
    }
    q = src.stats()[features.STATE]
    col = src.state.double().numpy()
    np.testing.assert_allclose(q["q01"], np.quantile(col, 0.01, axis=0))
    np.testing.assert_allclose(q["q99"], np.quantile(col, 0.99, axis=0))
    traj = offsets.TrajectorySource([offsets.Trajectory(col, col)]).stats()[features.STATE]
    np.testing.assert_allclose(traj["q90"], np.quantile(col, 0.9, axis=0))
