"""The demo's animated rollout: one row of env frames per mode, outcome borders."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_gif(
    path: Path,
    frames: dict[str, np.ndarray],
    status: dict[str, np.ndarray],
    fps: float,
    labels: dict[str, str] | None = None,
) -> Path:
    """One row per mode, `keep` envs per row, a border turning green/red when an env ends
    in success/failure. frames[mode]: [T, keep, S, S, 3] uint8; status[mode]: [T, keep]
    (0 running, 1 success, -1 failure)."""
    from PIL import Image, ImageDraw

    modes = list(frames)
    t_max = max(len(f) for f in frames.values())
    keep, size = frames[modes[0]].shape[1], frames[modes[0]].shape[2]
    label_w, pad = 70, 4
    width = label_w + keep * (size + pad)
    height = len(modes) * (size + pad) + 18
    images = []
    for t in range(t_max):
        canvas = Image.new("RGB", (width, height), (255, 255, 255))
        draw = ImageDraw.Draw(canvas)
        draw.text((4, 3), f"tick {t}", fill=(0, 0, 0))
        for r, mode in enumerate(modes):
            f = frames[mode]
            ti = min(t, len(f) - 1)
            y = 18 + r * (size + pad)
            draw.text((4, y + size // 2 - 12), mode, fill=(0, 0, 0))
            if labels and mode in labels:
                draw.text((4, y + size // 2 + 2), labels[mode], fill=(90, 90, 90))
            for e in range(keep):
                x = label_w + e * (size + pad)
                canvas.paste(Image.fromarray(f[ti, e]), (x, y))
                if status[mode][ti, e]:
                    color = (40, 170, 40) if status[mode][ti, e] > 0 else (210, 40, 40)
                    draw.rectangle([x, y, x + size - 1, y + size - 1], outline=color, width=3)
        images.append(canvas)
    images += [images[-1]] * int(fps)  # hold the last frame for a second
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
