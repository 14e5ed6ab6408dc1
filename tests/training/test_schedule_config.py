import math
from pathlib import Path

import pytest

from vlash.training import cli, schedule
from vlash.training.config import OptimizerConfig, TrainConfig

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "train"


def test_paper_defaults():
    o = TrainConfig().optimizer
    assert (o.lr, o.betas, o.weight_decay, o.warmup_steps, o.decay_steps, o.decay_lr) == (
        5e-5,
        (0.9, 0.95),
        1e-10,
        1000,
        30000,
        2.5e-6,
    )


def test_cosine_schedule_with_warmup():
    o = OptimizerConfig(lr=1.0, warmup_steps=4, decay_steps=14, decay_lr=0.1)
    assert schedule.lr_at(0, o) == pytest.approx(1 / 5)
    assert schedule.lr_at(3, o) == pytest.approx(4 / 5)
    assert schedule.lr_at(4, o) == pytest.approx(1.0)
    assert schedule.lr_at(9, o) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.5)))
    assert schedule.lr_at(14, o) == pytest.approx(0.1)
    assert schedule.lr_at(100, o) == pytest.approx(0.1)
    lrs = [schedule.lr_at(s, o) for s in range(4, 15)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))


def test_yaml_and_dotted_overrides(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("steps: 7\noptimizer:\n  lr: 1.0e-3\ndataset:\n  max_offset: 2\n")
    cfg = cli.parse([str(path), "--optimizer.lr=2e-4", "--lora.enabled=true"])
    assert (
        cfg.steps == 7
        and cfg.optimizer.lr == 2e-4
        and cfg.dataset.max_offset == 2
        and cfg.lora.enabled
    )
    assert cfg.optimizer.betas == (0.9, 0.95)


@pytest.mark.parametrize("policy", ["small_vla", "pi0", "pi05", "smolvla"])
@pytest.mark.parametrize("mode", ["sync", "async", "async_lora"])
def test_shipped_configs_parse(policy, mode):
    cfg = cli.parse([str(CONFIGS / f"{policy}_{mode}.yaml")])
    assert cfg.policy.type == policy
    assert cfg.dataset.max_offset == (0 if mode == "sync" else 3)
    assert cfg.lora.enabled == (mode == "async_lora")
    assert cfg.optimizer.lr == (1e-3 if policy == "small_vla" else 5e-5)
    assert cfg.optimizer.betas == (0.9, 0.95) and cfg.optimizer.weight_decay == 1e-10


def test_metrics_trim_drops_later_and_truncated_lines(tmp_path):
    from vlash.training import trainer

    path = tmp_path / "metrics.jsonl"
    path.write_text(
        '{"step": 1, "loss": 1.0}\n{"step": 2, "loss": 0.9}\n{"step": 3, "loss": 0.8}\n{"step": 4, "lo'
    )
    trainer._trim_metrics(path, 2)
    assert path.read_text() == '{"step": 1, "loss": 1.0}\n{"step": 2, "loss": 0.9}\n'


@pytest.mark.parametrize("variant", ["plain", "offsets"])
@pytest.mark.parametrize("task", ["balance", "catch", "goalie", "reach_jump", "whack_a_mole"])
def test_shipped_flow_mixer_configs_parse_and_match_the_bench_configs(task, variant):
    from vlash.bench import delays_train

    cfg = cli.parse([str(CONFIGS / f"flow_mixer_{task}_{variant}.yaml")])
    assert cfg == delays_train.train_config(task, variant)
    assert cfg.policy.type == "flow_mixer" and cfg.dataset.kind == "sim_expert"
    assert cfg.dataset.sim.task == task and cfg.dataset.action_kind == "delta"
    assert cfg.dataset.max_offset == delays_train.VARIANTS[variant]
    assert cfg.steps == delays_train.DEFAULT_STEPS[variant] == cfg.optimizer.decay_steps
    o = cfg.optimizer
    assert (o.lr, o.betas, o.weight_decay, o.grad_clip_norm) == (1e-3, (0.9, 0.999), 1e-4, 1.0)
    assert (o.warmup_steps, o.decay_lr, cfg.batch_size) == (cfg.steps // 20, 0.0, 256)


def test_flow_mixer_schedule_is_warmup_then_cosine_to_zero():
    from vlash.bench import delays_train

    o = delays_train.train_config("goalie", "plain").optimizer  # 4000 steps, warmup 200
    assert schedule.lr_at(0, o) == pytest.approx(1e-3 / 201)
    assert schedule.lr_at(199, o) == pytest.approx(1e-3 * 200 / 201)
    assert schedule.lr_at(200, o) == pytest.approx(1e-3)
    assert schedule.lr_at(2100, o) == pytest.approx(1e-3 * 0.5)
    assert schedule.lr_at(4000, o) == pytest.approx(0.0, abs=1e-12)


def test_a_run_shorter_than_the_decay_gets_the_schedule_fitted_to_it():
    o = OptimizerConfig(lr=1.0, warmup_steps=1000, decay_steps=30000, decay_lr=0.1)
    short = schedule.fitted(o, 3000)
    assert (short.warmup_steps, short.decay_steps) == (100, 3000)
    assert schedule.lr_at(99, short) < 1.0 and schedule.lr_at(100, short) == pytest.approx(1.0)
    assert schedule.lr_at(2999, short) == pytest.approx(0.1, abs=1e-5)  # decayed by the end
    assert schedule.lr_at(2999, o) > 0.9  # unfitted: hardly decayed at all
    assert schedule.fitted(o, 30000) == o and schedule.fitted(o, 50000) == o
    kept = OptimizerConfig(warmup_steps=1000, decay_steps=30000, scale_to_steps=False)
    assert schedule.fitted(kept, 3000) == kept
