# smolvla, async_lora: offset fine-tuning for asynchronous inference, shared observation (Delta_max = 3), LoRA adapters
# Paper appendix: AdamW 5e-5, betas (0.9, 0.95), wd 1e-10, cosine 1k warmup -> 2.5e-6.
# Effective batch 32 (targets per step) = batch_size * (max_offset + 1) * grad_accum * processes.
output_dir: outputs/train/smolvla_async_lora
steps: 30000
batch_size: 8
grad_accum: 1
save_every: 1000
log_every: 10
dataset:
  kind: lerobot
  repo_id: lerobot/libero
  max_offset: 3
  shared_observation: true
policy:
  type: smolvla
  pretrained_path: lerobot/smolvla_base
  horizon: 50
optimizer:
  lr: 5.0e-5
  betas: [0.9, 0.95]
  weight_decay: 1.0e-10
  warmup_steps: 1000
  decay_steps: 30000
  decay_lr: 2.5e-6
lora:
  enabled: true
  r: 16
  alpha: 32
  target_modules: ["q_proj", "k_proj", "v_proj", "o_proj"]
  modules_to_save: ["state_proj", "action_in_proj", "action_out_proj", "action_time_mlp_in", "action_time_mlp_out"]
