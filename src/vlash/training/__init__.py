"""Fine-tuning with offsets: config, schedule, checkpoints, LoRA and the trainer loop."""
