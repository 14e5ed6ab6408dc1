# flow_mixer on any LeRobotDataset (state + optional environment_state, no images):
#   vlash train configs/train/flow_mixer_lerobot.yaml --dataset.repo_id=ORG/NAME \
#     [--dataset.root=DIR] [--dataset.action_kind=absolute] [--dataset.action_kinds=[delta,delta,effort]] \
#     [--dataset.action_scale=[0.01,0.01,1]] [--dataset.action_low=[-1,-1,-1]] [--dataset.action_high=[1,1,1]]
# The action space (kinds, scale, bounds) is saved in the checkpoint and drives the
# roll-forward at `vlash eval` / `vlash run`. Offsets d ~ U{0..4} (VLASH); shared observation
# off (the flow mixer has no images to share). CPU, one torch thread.
dataset:
  kind: lerobot
  max_offset: 4
  shared_observation: false
  action_kind: delta
policy:
  type: flow_mixer
  width: 48
  num_steps: 5
  channel_hidden: 128
optimizer:
  lr: 0.001
  betas:
  - 0.9
  - 0.999
  weight_decay: 0.0001
  grad_clip_norm: 1.0
  warmup_steps: 200
  decay_steps: 4000
  decay_lr: 0.0
output_dir: outputs/train/flow_mixer_lerobot
steps: 4000
batch_size: 256
save_every: 4000
keep_last_n: 1
log_every: 500
cpu: true
num_threads: 1
progress: false
