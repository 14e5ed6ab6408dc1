"""Copy a tree of trained benchmark checkpoints and A2C2 heads into a shippable one: only what
loading needs (each checkpoint's `pretrained_model` files, each head's weights and meta), the
same relative layout, heads re-pointed at their base by its name in the tree (no machine
paths). The shipped sets in `src/vlash/assets/` are made with it:

    python -m vlash.bench.ship outputs/methods/h8/seed0 src/vlash/assets/methods/h8/seed0
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from vlash.cli_args import parse, usage_error
from vlash.policies import a2c2, pretrained


def ship(src: str | Path, dst: str | Path) -> list[Path]:
    """Copy every checkpoint and head under `src` to the same place under `dst` (replacing
    what is there). Returns the shipped directories; ValueError when `src` holds none."""
    src, dst = Path(src), Path(dst)
    shipped: list[Path] = []
    for d in sorted(p for p in src.rglob("*") if p.is_dir()):
        if any(
            part in (pretrained.CHECKPOINTS_DIR, pretrained.PRETRAINED_DIR)
            for part in d.relative_to(src).parts
        ):
            continue  # inside a training output dir: resolved from its top
        if a2c2.is_corrector(d):
            files = [d / a2c2.WEIGHTS, d / a2c2.META]
        elif pretrained.is_checkpoint(d):
            model = pretrained.resolve(d)
            files = sorted(f for f in model.iterdir() if f.is_file())
        else:
            continue
        out = dst / d.relative_to(src)
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        for f in files:
            shutil.copy2(f, out / f.name)
        if a2c2.is_corrector(d):
            meta = json.loads((out / a2c2.META).read_text())
            meta["base"] = Path(meta["base"]).name  # its sibling in the shipped tree
            (out / a2c2.META).write_text(json.dumps(meta, indent=2) + "\n")
        shipped.append(out)
    if not shipped:
        raise ValueError(f"no checkpoint or A2C2 head under {src}")
    return shipped


@dataclass(frozen=True)
class ShipConfig:
    """Copy a tree of trained checkpoints and A2C2 heads into a shippable one."""

    src: str  # a tree written by vlash.bench.delays_train (--out)
    dst: str  # where the loadable copy goes


def main(argv: list[str] | None = None) -> int:
    prog = "python -m vlash.bench.ship"
    args = parse(ShipConfig, argv, prog=prog, positional=("src", "dst"))
    try:
        shipped = ship(args.src, args.dst)
    except ValueError as e:
        raise usage_error(prog, str(e)) from None
    size = sum(f.stat().st_size for d in shipped for f in d.iterdir())
    print(f"shipped {len(shipped)} directories, {size / 1e6:.1f} MB -> {args.dst}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
