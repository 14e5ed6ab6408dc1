# small_vla, sync: plain fine-tuning (Delta_max = 0), the synchronous baseline
# The small VLA trains from scratch on CPU, so its peak lr is higher than the paper's
# fine-tuning value (5e-5); the schedule shape, betas and weight decay are the paper's.
# Effective batch 32 (targets per step) = batch_size * (max_offset + 1) * grad_accum * processes.
output_dir: outputs/train/small_vla_sync
steps: 2000
batch_size: 32
grad_accum: 1
save_every: 1000
log_every: 10
dataset:
  kind: synthetic
  max_offset: 0
  shared_observation: false
policy:
  type: small_vla
  horizon: 8
optimizer:
  lr: 1.0e-3
  betas: [0.9, 0.95]
  weight_decay: 1.0e-10
  warmup_steps: 100
  decay_steps: 2000
  decay_lr: 5.0e-5
lora:
  enabled: false
  r: 16
  alpha: 32
  target_modules: ["qkv", "proj"]
  modules_to_save: ["state_in", "action_in", "action_time", "action_out"]
