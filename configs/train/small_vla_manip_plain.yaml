# small_vla on the MuJoCo manipulation suite (vlash.sim.manip), plain fine-tuning (Delta_max = 0): the sync / naive / RTC / vlash_no_offsets policy.
# Demonstrations: `vlash bench manipulation --train` records them (160 per task, DART-style
# drift in the free moves: a LeRobotDataset v3.0 with video at outputs/manip/dataset), read
# with LeRobot's own loading path. Image encoder: spatial-softmax keypoints (also fed to the
# state token) with +-2 px shift augmentation, initialized from a pre-training on simulator
# labels (object positions; `python -m vlash.sim.manip.encoder_pretrain --out
# outputs/manip/encoder.safetensors`, also run by --train; see its docstring for why).
# Absolute joint targets + a discrete gripper; state_from=action: for d >= 1 the state is the
# last pending command, which is what the engine's roll-forward gives an absolute action. The
# gripper's state is its measured closure, driven by no action (state_source -1): the
# roll-forward keeps it, and the offset samples keep it at the observation.
# 16 observations per step.
output_dir: outputs/manip/checkpoints/small_vla-plain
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
  max_offset: 0
  shared_observation: false
  state_from: action
  action_kinds: [absolute, absolute, absolute, absolute, absolute, discrete]
  state_source: [0, 1, 2, 3, 4, -1]
policy:
  type: small_vla
  horizon: 16
  image_size: 48
  patch_size: 8
  max_text_len: 40
  width: 64
  depth: 2
  heads: 4
  image_encoder: keypoints
  keypoints: 16
  image_shift: 2
  init_encoder: outputs/manip/encoder.safetensors
optimizer:
  lr: 1.0e-3
  betas: [0.9, 0.95]
  weight_decay: 1.0e-10
  warmup_steps: 200
  decay_steps: 5000
  decay_lr: 5.0e-5
