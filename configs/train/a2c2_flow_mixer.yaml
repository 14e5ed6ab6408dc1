# A2C2's per-tick correction head (Sendai et al. 2025) on a frozen flow-mixer checkpoint of
# `vlash bench delays` (`vlash.training.a2c2`): the base's own demos regenerated from its
# checkpoint, delays d ~ U{0..4} simulated offline, chunks aligned as --mode executes them.
#   vlash train a2c2 configs/train/a2c2_flow_mixer.yaml --base_path=CKPT --mode=naive
# mode: naive (method a2c2), vlash (vlash_a2c2, on an offsets checkpoint) or rtc_train
# (rtc_train_a2c2, on a training-time-RTC checkpoint). Fields not listed keep the defaults.
mode: naive
max_delay: 4
episodes: 1024
anchors: 16384
steps: 3000
batch_size: 512
lr: 0.001
hidden: 256
layers: 3
seed: 0
output_dir: outputs/a2c2
