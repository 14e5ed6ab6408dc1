"""``VlashPi05Policy``: LeRobot's pi0.5 plus vlash's state projection (see
`vlash.policies.vlash_pi05`).

The projection lives at ``model.vlash_state_projection`` so that LeRobot's pi0.5 loader,
which prefixes every key without ``model.`` and loads strictly, keeps it. Inference is
vlash's sampling loop over LeRobot's prefix cache (`vlash.policies.lerobot_rtc`) with the
projected state added to the adaRMS condition: the same computation `vlash run` does, so
LeRobot's tools get the same actions.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.policies.pi05.modeling_pi05 import PI05Policy
from torch import Tensor, nn

from vlash.core import features as _features
from vlash.policies.lerobot_adapters import zero_state_projection
from vlash.policies.vlash_pi05.configuration_vlash_pi05 import TYPE, VlashPi05Config

PROJECTION_KEY = "model.vlash_state_projection"
"""The projection's weights in model.safetensors (``.weight``, ``.bias``)."""


class VlashPi05Policy(PI05Policy):
    config_class = VlashPi05Config
    name = TYPE

    def __init__(self, config: VlashPi05Config, **kwargs: Any):
        super().__init__(config, **kwargs)
        self.model.vlash_state_projection = zero_state_projection(self).to(config.device)

    @property
    def state_projection(self) -> nn.Linear:
        proj = self.model.vlash_state_projection
        assert isinstance(proj, nn.Linear)
        return proj

    def state_offset(self, normalized_state: Tensor) -> Tensor:
        """The adaRMS offset [B, width] of a normalized state [B, S] (zero-padded to
        max_state_dim), as in training."""
        pad = self.config.max_state_dim - normalized_state.shape[-1]
        state = torch.nn.functional.pad(normalized_state, (0, pad))
        weight = self.state_projection.weight
        return self.state_projection(state.to(weight.device, weight.dtype))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """A chunk [B, H, A] from a preprocessed batch (LeRobot's pi0.5 preprocessor: the
        normalized state stays under ``observation.state``)."""
        from vlash.policies import lerobot_rtc as _lrtc

        unsupported = sorted(k for k in kwargs if k != "noise")
        if unsupported:
            raise ValueError(
                f"vlash_pi05.predict_action_chunk takes noise only, not {unsupported}: run "
                "RTC through vlash (vlash run / eval --mode=rtc)"
            )
        self.eval()
        offset = self.state_offset(batch[_features.STATE])
        chunk = _lrtc.sample_chunk(self, batch, noise=kwargs.get("noise"), cond_offset=offset)
        return chunk[:, :, : _lrtc.action_dim(self)]

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        raise NotImplementedError(
            "vlash_pi05 trains with `vlash train` (offsets, shared observation, the state "
            "projection in the loss); LeRobot's pi0.5 loss would ignore the projection"
        )


def save_pretrained(policy: PI05Policy, projection: nn.Module, directory: Any) -> None:
    """Save a pi0.5 (``PI05Policy``) and `projection` as one ``vlash_pi05`` dir: the
    projection rides in the model's own save under `PROJECTION_KEY` (written once; LeRobot's
    loader loads strictly, so a pi0.5 loader refuses the extra keys instead of running
    without them), then the config's type is set."""
    import json
    from pathlib import Path

    if not isinstance(policy, PI05Policy):
        raise ValueError(f"a state projection is pi0.5's, not {type(policy).__name__}'s")
    policy.model.vlash_state_projection = projection
    try:
        policy.save_pretrained(str(directory))
    finally:
        del policy.model.vlash_state_projection  # the caller's policy stays a pi0.5
    config_file = Path(directory) / "config.json"
    config = json.loads(config_file.read_text())
    config["type"] = TYPE
    config_file.write_text(json.dumps(config, indent=4))
