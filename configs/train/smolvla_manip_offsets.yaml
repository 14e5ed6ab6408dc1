# LeRobot SmolVLA on the MuJoCo manipulation suite (vlash.sim.manip), offset fine-tuning with shared observation (Delta_max = 3): the VLASH policy.
# Base: a SmolVLA with a small local SmolVLM (4 layers of width 128, 64 px camera,
# every part trainable), written by `python -m vlash.sim.manip.smolvla_base` (also run by
# `vlash bench manipulation --train --policies smolvla`): the published smolvla_base cannot be
# downloaded offline. With hub access --policy.pretrained_path=lerobot/smolvla_base is the
# intended route (not run here: no download; its camera keys may need renaming).
# Demonstrations, action kinds and state sources: as configs/train/small_vla_manip_offsets.yaml
# (absolute joint targets + a discrete gripper; state_from=action; the gripper's measured
# closure is driven by no action). LeRobot's own preprocessor (normalization, tokenizer) runs
# on every batch; the loss is vlash's packed flow loss over SmolVLA's backbone.
# 16 observations per step (offsets: each with its max_offset + 1 = 4 branches packed in one sequence).
output_dir: outputs/manip/checkpoints/smolvla-offsets
steps: 5000
batch_size: 16
save_every: 2500
keep_last_n: 2
log_every: 50
num_threads: 1
dataset:
  kind: lerobot
  repo_id: vlash/manip_sim
  root: outputs/manip/dataset
  max_offset: 3
  shared_observation: true
  state_from: action
  action_kinds: [absolute, absolute, absolute, absolute, absolute, discrete]
  state_source: [0, 1, 2, 3, 4, -1]
policy:
  type: smolvla
  pretrained_path: outputs/manip/smolvla_base
  horizon: 16
optimizer:
  lr: 3.0e-4
  betas: [0.9, 0.95]
  weight_decay: 1.0e-10
  warmup_steps: 300
  decay_steps: 5000
  decay_lr: 1.0e-5
