# flow_mixer, goalie, offsets_rtc_train: the `vlash bench delays` checkpoint
# goalie-delta-offsets_rtc_train (`python -m vlash.bench.delays_train --variants
# offsets_rtc_train`, built by `vlash.bench.delays_train.train_config`). VLASH and
# training-time RTC together: per sample d ~ U{0..4}, observation o_t, state s_t+d (the state
# after the d committed actions), chunk a_t.. with its first d actions clean and unlossed.
# Optimizer as the plain config. Fields not listed keep TrainConfig's defaults.
dataset:
  kind: sim_expert
  max_offset: 4
  shared_observation: false
  action_kind: delta
  sim:
    task: goalie
    episodes: 1024
    disturbance: 0.25
    seed: 0
policy:
  type: flow_mixer
  width: 48
  num_steps: 5
  channel_hidden: 128
rtc_train:
  max_delay: 4
  state_offset_from_prefix: true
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
output_dir: outputs/delays/checkpoints/goalie-delta-offsets_rtc_train
steps: 4000
batch_size: 256
save_every: 4000
keep_last_n: 1
log_every: 500
cpu: true
num_threads: 1
progress: false
