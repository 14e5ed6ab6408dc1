# flow_mixer, balance, plain: the `vlash bench delays` checkpoint balance-delta-plain
# (`python -m vlash.bench.delays_train` trains it from this same config, built by
# `vlash.bench.delays_train.train_config`). The RTC paper's MLP-Mixer flow policy on the
# scripted expert's successful demos at disturbance 0.25; no offset augmentation.
# The old in-policy fit loop as config: AdamW 1e-3 (betas 0.9/0.999, wd 1e-4), grad clip 1,
# linear warmup over steps/20 then cosine to 0, batch 256, one torch thread.
# Fields not listed keep TrainConfig's defaults.
dataset:
  kind: sim_expert
  max_offset: 0
  shared_observation: false
  action_kind: delta
  sim:
    task: balance
    episodes: 1024
    disturbance: 0.25
    seed: 0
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
output_dir: outputs/delays/checkpoints/balance-delta-plain
steps: 4000
batch_size: 256
save_every: 4000
keep_last_n: 1
log_every: 500
cpu: true
num_threads: 1
progress: false
