"""The `vlash run` configuration: draccus, so YAML files and ``--a.b=c`` flags both work.

``--robot.type=so101_follower --robot.port=...`` goes through LeRobot's own `RobotConfig`
registry (every LeRobot robot, third-party ``lerobot_robot_*`` plugins, and ``vlash_sim``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal, get_args

from lerobot.robots.config import RobotConfig

import vlash.sim.config_lerobot_robot  # noqa: F401  (registers --robot.type=vlash_sim)
from vlash.runtime.modes import MODES, ModeName

log = logging.getLogger(__name__)

WorkerKind = Literal["thread", "process"]

LEROBOT_DEVICE_MODULES = (
    "lerobot.cameras.opencv",
    "lerobot.cameras.realsense",
    "lerobot.cameras.zmq",
    "lerobot.robots.bi_openarm_follower",
    "lerobot.robots.bi_rebot_b601_follower",
    "lerobot.robots.bi_so_follower",
    "lerobot.robots.earthrover_mini_plus",
    "lerobot.robots.hope_jr",
    "lerobot.robots.koch_follower",
    "lerobot.robots.lekiwi",
    "lerobot.robots.omx_follower",
    "lerobot.robots.openarm_follower",
    "lerobot.robots.reachy2",
    "lerobot.robots.rebot_b601_follower",
    "lerobot.robots.so_follower",
    "lerobot.robots.unitree_g1",
)
"""The modules whose import registers LeRobot's robot and camera configs (the list
``lerobot-rollout`` imports), so ``--robot.type`` / ``--robot.cameras`` know them."""


DEVICE_PLUGIN_PREFIXES = ("lerobot_robot_", "lerobot_camera_", "lerobot_teleoperator_")
"""LeRobot's plugin rule (a distribution of that name is imported), for devices only: a
policy plugin can cost seconds to import (pi0.5's brings transformers), and `vlash run`
registers one only when a checkpoint needs it (`vlash.policies.lerobot_adapters.policy_class`)."""


def register_lerobot_devices() -> None:
    """Register LeRobot's robots and cameras and the installed ``lerobot_robot_*`` /
    ``lerobot_camera_*`` / ``lerobot_teleoperator_*`` plugins in LeRobot's registries (before
    parsing a RunConfig)."""
    import importlib.metadata

    for name in LEROBOT_DEVICE_MODULES:
        try:
            importlib.import_module(name)
        except Exception as e:  # a robot whose optional SDK is broken must not block others
            log.debug("could not import %s: %s", name, e)
    for dist in importlib.metadata.distributions():
        name = dist.metadata.get("Name") or ""
        if name.startswith(DEVICE_PLUGIN_PREFIXES):
            try:
                importlib.import_module(name)
            except Exception:  # as LeRobot does: a broken plugin is logged, the rest work
                log.exception("could not import the LeRobot plugin %s", name)


@dataclass
class PolicyConfig:
    path: str = ""
    """A `vlash train` output / step / pretrained_model dir, a vlash flow checkpoint, or a
    LeRobot pretrained dir (or hub id) without vlash.json."""
    device: str = "cpu"
    num_steps: int | None = None
    """Flow-matching steps per inference (vlash policies; None: the checkpoint's)."""
    num_threads: int | None = None
    """torch intra-op threads where inference runs. None: on CPU all cores but one (the
    control loop's: oversubscribed cores slow a tiny model ~10x); on GPU torch's default."""


@dataclass
class CorrectorConfig:
    path: str = ""
    """An A2C2 correction head (`vlash train a2c2`) for --policy.path: it runs on the control
    thread every tick and corrects the chunk's action from the newest observation. Empty:
    none. Its mode must be --mode's, and the robot's observation must carry the vectors it
    reads (a2c2.json's obs_keys)."""


@dataclass
class FaultConfig:
    max_frame_reuse: int = 3
    """A missing / stale camera frame is replaced by the last one for this many consecutive
    ticks; past that the robot holds until frames come back."""
    inference_retries: int = 2
    """A policy call that raises is retried this many consecutive times (holding
    meanwhile); then the robot holds and the run stops."""
    inference_timeout_s: float = 30.0
    """An inference still running after this long stops the run (hold, disconnect)."""

    def __post_init__(self) -> None:
        if self.max_frame_reuse < 0 or self.inference_retries < 0:
            raise ValueError("faults.max_frame_reuse and faults.inference_retries must be >= 0")
        if not self.inference_timeout_s > 0:
            raise ValueError("faults.inference_timeout_s must be > 0")


@dataclass
class RunConfig:
    robot: RobotConfig | None = None
    """LeRobot's robot config: --robot.type=so101_follower|vlash_sim|... and its fields."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """The checkpoint (--policy.path: a vlash or LeRobot one) and how it runs."""
    task: str = ""
    """The instruction handed to the policy (needed by VLAs)."""
    fps: float | None = None
    """Control rate; default: the robot config's `fps` if it has one, else 30."""
    mode: ModeName = "vlash"
    """How chunks are scheduled: sync, naive async, rtc, vlash (and their combinations)."""
    execution_horizon: int = 8
    """K: actions executed from each chunk (macro-actions when quantizing)."""
    quantize: float = 1.0
    """q >= 1: merge q actions into one macro-action (VLASH's action quantization)."""
    duration: float = 0.0
    """Seconds to run; 0: until stopped (Ctrl-C)."""
    rename_map: dict[str, str] = field(default_factory=dict)
    """Robot observation key -> policy key, as LeRobot's, e.g.
    '{"observation.images.front": "observation.images.camera1"}'."""
    display_data: bool = False
    """Stream observations and actions to rerun (pip install 'vlash[rerun]')."""
    dry_run: bool = False
    """Read the robot and run the policy, log what would be sent, send nothing."""
    return_to_initial_position: bool = False
    """At the end, after the hold, move back to the joint positions read at start-up."""
    return_duration_s: float = 3.0
    """How long the move back to the start-up position takes."""
    worker: WorkerKind = "thread"
    """Where inference runs: a thread (the model loads once, in this process) or a child
    process (CPU inference that would otherwise contend for the GIL)."""
    latency_window: int = 16
    """Measured delays the estimate looks back over."""
    latency_percentile: float = 90.0
    """The delay estimate: this percentile of the last `latency_window` measured delays."""
    latency_warmup: int = 1
    """Measured inferences left out of the estimate (the first calls include warm-up)."""
    corrector: CorrectorConfig = field(default_factory=CorrectorConfig)
    """An A2C2 correction head run every tick (--corrector.path)."""
    faults: FaultConfig = field(default_factory=FaultConfig)
    """What a failed inference, a stale frame or a dead worker does."""
    server: str | None = None
    """HOST:PORT or ws[s]://HOST:PORT of a policy server: `vlash serve` (every mode), or any
    server speaking openpi's websocket policy protocol (its chunk size from
    --server_horizon; sync / naive / vlash, not rtc). The policy runs there (--policy.path
    is then unused); its token, if it needs one, is read from VLASH_SERVE_TOKEN."""
    server_ca: str | None = None
    """A CA / certificate file: connect to --server over TLS, verifying it with this."""
    server_jpeg: int | None = None
    """Send camera frames as JPEG of this quality (1-100; None: raw uint8, lossless; vlash
    serve only)."""
    server_reconnect_s: float = 60.0
    """A lost server is reconnected for this long (the robot holding), then the run stops;
    well above a restart of `vlash serve` with a large model (load + first call)."""
    server_max_age_s: float | None = None
    """A reply older than this (seconds from its observation) is discarded, never executed
    (counted: stale_replies_discarded); default: one chunk's duration, H / quantize / fps."""
    server_obs_map: dict[str, str] | None = None
    """openpi servers: vlash observation key -> the server's key (default: task -> prompt,
    observation.images.<cam> -> observation/<cam>, observation.state -> observation/state)."""
    server_horizon: int | None = None
    """openpi servers: the chunk size of their actions (a stock openpi server does not say)."""
    seed: int | None = None
    """Seed of the policy's sampling noise, a simulated robot's reset and the engine (None: unseeded)."""
    json: str | None = None
    """Write the run report (metrics, per-inference delay estimates and offsets) here."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; valid: {list(MODES)}")
        if self.worker not in get_args(WorkerKind):
            raise ValueError(f"unknown worker {self.worker!r}; valid: {list(get_args(WorkerKind))}")
        if self.fps is not None and not (self.fps > 0 and math.isfinite(self.fps)):
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if self.duration < 0:
            raise ValueError(f"duration must be >= 0, got {self.duration}")
        if self.quantize < 1:
            raise ValueError(f"quantize must be >= 1, got {self.quantize}")
        if self.execution_horizon < 1:
            raise ValueError(f"execution_horizon must be >= 1, got {self.execution_horizon}")
        if self.server_jpeg is not None and not 1 <= self.server_jpeg <= 100:
            raise ValueError(f"server_jpeg must be in [1, 100], got {self.server_jpeg}")
        if self.server_max_age_s is not None and not self.server_max_age_s > 0:
            raise ValueError(f"server_max_age_s must be > 0, got {self.server_max_age_s}")

    def control_fps(self) -> float:
        if self.fps is not None:
            return float(self.fps)
        return float(getattr(self.robot, "fps", None) or 30.0)
