"""`vlash eval --env.type=...`: success vs inference delay on LeRobot's own simulators.

    vlash eval --env.type=pusht --env.obs_type=environment_state_agent_pos \\
        --policy.path=CKPT --modes sync naive vlash --delays 0 1 2 --execution_horizon 2
    vlash eval --config configs/eval/libero_paper.yaml --policy.path=CKPT

The env is any registered LeRobot `EnvConfig` (libero, pusht, aloha, metaworld, ...; its
``--env.*`` fields parsed by draccus, as `lerobot-eval` does) built with LeRobot's `make_env`
(vector envs, {suite: {task_id: env}}) and its env processors (e.g. LIBERO's). The policy is a
vlash checkpoint or a LeRobot pretrained dir of any type with `predict_action_chunk`, with its
own LeRobot pre/post-processors (`vlash.policies.loading`). Each (mode, Δ, K) point runs every
task's vector env through the engine under the simulated clock (inference takes exactly Δ
control steps); success is the env's info["is_success"] (final_info included). Outputs are
those of `vlash eval --env` (`vlash.sim.sweep_report`): one row per suite + the suite mean,
table / JSON (`--json FILE`) / plot; `--execution_horizon K` fixes K for every Δ (the paper's
LIBERO protocol: K = 5, Δ = 0..4), else K = max(Δ, 1). `--videos N` writes the first N
episodes of each point as mp4 (LeRobot's `write_video`), like lerobot-eval.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlash.cli_args import usage_error
from vlash.core import features as _features
from vlash.core.action_space import ActionSpace
from vlash.report import machine, table, write_json
from vlash.runtime import methods as _methods
from vlash.runtime.adapters import GymRobot
from vlash.sim import sweep_report as _report

DELAYS = (0, 1, 2, 3, 4)


class LeRobotEnvRobot(GymRobot):
    """A LeRobot `make_env` vector env as a robot: observations through LeRobot's own
    `preprocess_observation` and the env's preprocessor (e.g. LIBERO's state and image
    flips), the task from the sub-envs (task_description, else task), actions through the
    env's postprocessor. `frames` collects the first `render` envs' `render()` per step."""

    def __init__(
        self,
        env: Any,
        action_space: ActionSpace,
        *,
        env_preprocessor: Any = None,
        env_postprocessor: Any = None,
        render: int = 0,
        reset_options: Mapping[str, Any] | None = None,
    ):
        """reset_options: passed to every reset (with LeRobot's new-rollout flag)."""
        super().__init__(env, action_space, obs_fn=self._observation)
        self.reset_options = dict(reset_options or {})
        self._pre = env_preprocessor
        self._post = env_postprocessor
        self.render = min(render, self.num_envs)
        self.frames: list[np.ndarray] = []
        self.tasks = self._tasks()

    def _tasks(self) -> list[str]:
        for attr in ("task_description", "task"):
            try:
                tasks = list(self.env.call(attr))
            except (AttributeError, NotImplementedError):
                continue
            if all(isinstance(t, str) for t in tasks):
                return tasks
        return [""] * self.num_envs

    def _observation(self, raw: Any) -> dict[str, np.ndarray]:
        import torch
        from lerobot.envs.utils import preprocess_observation

        obs: dict[str, Any] = preprocess_observation(raw)
        if self._pre is not None and getattr(self._pre, "steps", None):
            obs = self._pre(obs)
        out: dict[str, np.ndarray] = {}
        for k, v in obs.items():
            if isinstance(v, torch.Tensor):
                out[k] = v.detach().cpu().numpy()
            elif isinstance(v, np.ndarray):
                out[k] = v
        if _features.STATE not in out:
            raise KeyError(
                f"the env's observation has no {_features.STATE} after LeRobot's processing; "
                f"keys: {sorted(out)}"
            )
        out[_features.STATE] = out[_features.STATE].astype(np.float64)
        return out

    def reset(self, seed: int | None = None) -> None:
        from lerobot.envs.utils import NEW_ROLLOUT_OPTION

        options = {**self.reset_options, NEW_ROLLOUT_OPTION: True}
        self._obs, self.last_info = self.env.reset(seed=seed, options=options)
        self._done[:] = False
        self._success[:] = False
        self.rewards[:] = 0.0
        self.frames = []
        self._note_success(self.last_info, ~self._done)
        self._render()

    def get_observation(self) -> dict[str, Any]:
        out = super().get_observation()
        out[_features.TASK] = list(self.tasks)
        return out

    def send_action(self, action: np.ndarray) -> None:
        if self._post is not None and getattr(self._post, "steps", None):
            import torch

            out = self._post({_features.ACTION: torch.as_tensor(np.asarray(action))})
            action = np.asarray(torch.as_tensor(out[_features.ACTION]).cpu().numpy())
        was_done = self._done.all()
        super().send_action(action)
        if not was_done:
            self._render()

    def _render(self) -> None:
        if self.render:
            self.frames.append(np.stack(list(self.env.call("render"))[: self.render]))


# ---- configuration ---------------------------------------------------------------------


def action_space_of(spec: Mapping[str, Any], action_dim: int, state_dim: int) -> ActionSpace:
    """An ActionSpace from a config mapping: kinds (one per action dim, or one for all),
    state_source (one per state dim; -1 / null: driven by no action), scale / low / high."""
    kinds = spec.get("kinds", "absolute")
    kinds = [kinds] * action_dim if isinstance(kinds, str) else list(kinds)
    source = spec.get("state_source")
    if source is None:
        source = [i if i < action_dim else None for i in range(state_dim)]
    src = tuple(None if s is None or s < 0 else int(s) for s in source)
    return ActionSpace(kinds=tuple(kinds), state_dim=len(src), state_source=src).with_units(
        scale=spec.get("scale"), low=spec.get("low"), high=spec.get("high")
    )


def _methods_here() -> tuple[str, ...]:
    """The registry's methods this command runs: `vlash eval`'s, without an A2C2 head (no
    `--corrector` here)."""
    from vlash.evaluate import gym_eval

    return gym_eval.METHODS_WITHOUT_HEAD


def points(
    modes: list[str],
    delays: list[int],
    execution_horizon: int | None,
    horizons: list[int],
    horizon_delay: int,
    horizon: int,
) -> list[tuple[str, int, int]]:
    """Unique (mode, Δ, K): the delay panel (K fixed, or max(Δ, 1)) and the horizon panel."""
    from vlash.evaluate import gym_eval

    if execution_horizon is None:
        return gym_eval.points(modes, delays, horizons, horizon_delay, horizon)
    out = gym_eval.points(modes, [], horizons, horizon_delay, horizon) if horizons else []
    for mode in modes:
        m = _methods.method(mode, _methods_here())
        for d in delays:  # sync too: it holds for the Δ ticks of each inference
            k = execution_horizon
            kmax = m.max_execution_horizon(d, horizon)
            if not 1 <= k <= kmax:
                raise ValueError(
                    f"mode {mode} cannot run K={k} at Δ={d} with H={horizon}: valid K: 1..{kmax}"
                )
            if (mode, d, k) not in out:
                out.append((mode, d, k))
    return out


# ---- evaluation ------------------------------------------------------------------------


@dataclass
class PointResult:
    rows: list[dict[str, Any]]
    """One per suite: success over all its tasks' episodes."""
    timelines: list[Any]
    """Every episode batch's engine timeline, in run order."""
    videos: list[str]


def evaluate_point(
    envs: Mapping[str, Mapping[int, Any]],
    policy: Any,
    meta: Any,
    mode: str,
    delay: int,
    k: int,
    *,
    n_episodes: int,
    seed: int,
    max_steps: int | None,
    env_processors: tuple[Any, Any] = (None, None),
    estimator: Callable[..., Any] | None = None,
    videos: int = 0,
    videos_dir: Path | None = None,
    fps: int = 30,
) -> PointResult:
    """Every suite's tasks at one (mode, Δ, K): ceil(n_episodes / num_envs) episode batches
    per task (seeds seed, seed + num_envs, ...)."""
    from vlash.evaluate import gym_eval

    rows: list[dict[str, Any]] = []
    timelines: list[Any] = []
    paths: list[str] = []
    for suite, tasks in envs.items():
        successes: list[np.ndarray] = []
        returns: list[np.ndarray] = []
        errors: list[float] = []
        warning = None
        steps = calls = 0
        start = time.perf_counter()
        for task_id, vec in tasks.items():
            reps = math.ceil(n_episodes / vec.num_envs)
            limit = max_steps or int(list(vec.call("_max_episode_steps"))[0])
            for rep in range(reps):
                want = videos - len(paths) if videos_dir is not None else 0
                robot = LeRobotEnvRobot(
                    vec,
                    meta.action_space,
                    env_preprocessor=env_processors[0],
                    env_postprocessor=env_processors[1],
                    render=max(want, 0),
                )
                tl = gym_eval.run_point(
                    robot,
                    policy,
                    meta,
                    mode,
                    delay,
                    k,
                    seed=seed + rep * vec.num_envs,
                    max_steps=limit,
                    estimator=estimator,
                )
                timelines.append(tl)
                take = min(vec.num_envs, n_episodes - rep * vec.num_envs)
                successes.append(robot.success()[:take])
                returns.append(robot.rewards[:take])
                steps += vec.num_envs * len(tl.ticks)
                calls += len(tl.inferences)
                m = tl.metrics()
                if m["rollforward_rel_error_max"] is not None:
                    errors.append(float(m["rollforward_rel_error_max"]))
                warning = warning or m["rollforward_warning"]
                if robot.frames and videos_dir is not None:
                    paths += _write_videos(
                        robot.frames, videos_dir, f"{suite}_{task_id}_{mode}_d{delay}_k{k}", fps
                    )
        ok = np.concatenate(successes)
        p = float(ok.mean())
        rows.append(
            {
                "task": suite,
                "method": mode,
                "delay": delay,
                "horizon": k,
                "success_rate": p,
                "ci95": _report.ci95(p, len(ok)),
                "n": int(len(ok)),
                "num_tasks": len(tasks),
                "mean_return": float(np.concatenate(returns).mean()),
                "env_steps": steps,
                "policy_calls": calls,
                "rollforward_rel_error_max": max(errors) if errors else None,
                "rollforward_warning": warning,
                "wall_s": time.perf_counter() - start,
            }
        )
    return PointResult(rows, timelines, paths)


def _write_videos(frames: list[np.ndarray], directory: Path, stem: str, fps: int) -> list[str]:
    from lerobot.utils.io_utils import write_video

    directory.mkdir(parents=True, exist_ok=True)
    stacked = np.stack(frames)  # [T, n, H, W, C]
    out = []
    for i in range(stacked.shape[1]):
        path = directory / f"{stem}_ep{i}.mp4"
        write_video(str(path), list(stacked[:, i]), fps)
        out.append(str(path))
    return out


def fixed_k_table(results: list[dict], methods: list[str], k: int, task: str = "mean") -> str:
    """Success per method (columns) and Δ (rows) at a fixed execution horizon K."""
    rows = []
    for d in sorted({r["delay"] for r in results if r["horizon"] == k}):
        row: dict[str, Any] = {"Δ": d, "K": k}
        for name in methods:
            r = _report.lookup(results, task, name, d, k)
            row[name] = None if r is None else r["success_rate"]
        rows.append(row)
    return table(rows, [("Δ", "Δ"), ("K", "K")] + [(m, m) for m in methods])


def fixed_k_plot(
    results: list[dict], path: Path, tasks: list[str], methods: list[str], k: int, title: str
) -> Path:
    """Success vs Δ at a fixed K, one column per suite + the mean (95% CI bands)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = tasks + ["mean"]
    fig, axes = plt.subplots(1, len(cols), figsize=(3.1 * len(cols), 3.4), squeeze=False)
    delays = sorted({r["delay"] for r in results if r["horizon"] == k})
    for j, task in enumerate(cols):
        ax = axes[0][j]
        for name in methods:
            pts = [(d, _report.lookup(results, task, name, d, k)) for d in delays]
            found = [(d, r) for d, r in pts if r is not None]
            if not found:
                continue
            x = [d for d, _ in found]
            y = np.array([r["success_rate"] for _, r in found])
            e = np.array([r["ci95"] for _, r in found])
            _report.success_curve(ax, name, x, y, e)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.set_title(task)
        ax.set_xlabel(f"inference delay Δ (K = {k})")
        if j == 0:
            ax.set_ylabel("success rate")
    return _report.save_success_figure(fig, axes, title, path)


# ---- command ---------------------------------------------------------------------------


PROG = "vlash eval"


@dataclass
class EvalSetup:
    """A parsed `vlash eval --env.type` command: the env config, the settings, the policy
    source (no weights loaded yet)."""

    env: Any
    settings: dict[str, Any]


def parse(argv: list[str]) -> EvalSetup:
    """The command line (and its --config_path YAML, alias --config) -> the EnvConfig + the
    settings (`lerobot_eval_config.LeRobotEvalConfig`'s fields; the policy's as
    policy_path / policy_device, the methods as modes). ValueError says what is missing."""
    from vlash.cli_args import parse as parse_args
    from vlash.evaluate.lerobot_eval_config import ALIASES, LeRobotEvalConfig

    cfg = parse_args(LeRobotEvalConfig, argv, prog=PROG, aliases=ALIASES)
    if cfg.env is None:
        raise ValueError("--env.type is required (a LeRobot EnvConfig: pusht, aloha, libero, ...)")
    for name in cfg.methods:
        _methods.method(name, _methods_here())
    if cfg.n_episodes < 1 or any(d < 0 for d in cfg.delays):
        raise ValueError("--n_episodes must be >= 1 and delays >= 0")
    settings = {
        f.name: list(v) if isinstance(v := getattr(cfg, f.name), tuple) else v
        for f in dataclasses.fields(cfg)
        if f.name not in ("env", "policy", "methods")
    }
    settings |= {
        "modes": list(cfg.methods),
        "policy_path": cfg.policy.path,
        "policy_device": cfg.policy.device,
    }
    return EvalSetup(cfg.env, settings)


def load_policy(settings: Mapping[str, Any]) -> tuple[Any, Any]:
    """(ChunkPolicy, PolicyMeta) of --policy.path: a vlash checkpoint (its vlash.json action
    space and offsets) or a LeRobot pretrained dir / hub id of any type (the config's
    action_space, else absolute targets driving the state dims of the same index)."""
    from vlash.policies import loading, pretrained

    path = settings["policy_path"]
    if not path:
        raise ValueError("--policy.path is required (a vlash or LeRobot checkpoint)")
    source = loading.resolve_source(path)
    feats = source.features
    spec = settings.get("action_space")
    if spec is not None:
        space = action_space_of(spec, feats.action_dim, feats.state_dim)
    elif source.action_space is not None:
        space = source.action_space
    else:
        space = ActionSpace.absolute(feats.action_dim, state_dim=feats.state_dim)
    device = settings.get("policy_device") or "cpu"
    policy = loading.PolicyFactory(source, space, device=device)()
    if source.vlash_checkpoint:
        meta = pretrained.read_meta(source.path)
        if spec is not None:
            meta = pretrained.PolicyMeta(
                meta.policy_type, meta.horizon, space, meta.trained_offsets, meta.dataset
            )
    else:
        meta = pretrained.PolicyMeta(source.policy_type, policy.horizon, space)
    return policy, meta


def main(argv: list[str] | None = None) -> int:
    argv = list(argv or [])
    try:
        setup = parse(argv)
    except (ValueError, FileNotFoundError) as e:
        raise usage_error(PROG, str(e)) from None
    cfg = setup.settings
    from lerobot.envs.factory import make_env, make_env_pre_post_processors

    from vlash.evaluate import gym_eval

    try:
        policy, meta = load_policy(cfg)
        if "rtc" in cfg["modes"] and not policy.supports_rtc:
            raise ValueError(f"{cfg['policy_path']} does not support rtc (guided sampling)")
        grid = points(
            cfg["modes"],
            cfg["delays"],
            cfg["execution_horizon"],
            cfg["horizons"],
            cfg["horizon_delay"],
            meta.horizon,
        )
        estimator = gym_eval.resolve_callable(cfg["estimator"]) if cfg["estimator"] else None
    except (ValueError, FileNotFoundError, ImportError) as e:
        raise usage_error(PROG, str(e)) from None
    policy_cfg = getattr(getattr(policy, "policy", None), "config", None)
    processors = make_env_pre_post_processors(setup.env, policy_cfg)
    batch = min(cfg["batch_size"], cfg["n_episodes"])
    envs = make_env(setup.env, n_envs=batch)
    out = Path(cfg["out"])
    start = time.perf_counter()
    results: list[dict[str, Any]] = []
    video_paths: list[str] = []
    try:
        for mode, d, k in grid:
            res = evaluate_point(
                envs,
                policy,
                meta,
                _methods.METHODS[mode].mode,
                d,
                k,
                n_episodes=cfg["n_episodes"],
                seed=cfg["seed"],
                max_steps=cfg["max_steps"],
                env_processors=processors,
                estimator=estimator,
                videos=cfg["videos"],
                videos_dir=out / "videos" if cfg["videos"] else None,
                fps=int(getattr(setup.env, "fps", 30)),
            )
            results += res.rows
            video_paths += res.videos
            for r in res.rows:
                print(
                    f"{r['task']:16s} {mode:6s} Δ={d} K={k}: success {r['success_rate']:.3f}"
                    f" ± {r['ci95']:.3f} (n={r['n']})"
                    + (f"  [{r['rollforward_warning']}]" if r["rollforward_warning"] else "")
                )
    finally:
        for tasks in envs.values():
            for vec in tasks.values():
                vec.close()
    wall = time.perf_counter() - start
    everything = results + _report.task_means(results)
    suites = list(envs)
    name = f"{setup.env.type}:{setup.env.task}"
    title = f"vlash eval {name}: H={meta.horizon}, {cfg['n_episodes']} episodes per task"
    k_fixed = cfg["execution_horizon"]
    if k_fixed is None:
        panels = dict(
            delays=cfg["delays"], horizon_delay=cfg["horizon_delay"], max_horizon=meta.horizon
        )
        png = _report.plot(
            everything, out / "eval.png", suites, cfg["modes"], title=title, **panels
        )
        tables = _report.panel_tables(everything, cfg["modes"], **panels)
    else:
        png = fixed_k_plot(everything, out / "eval.png", suites, cfg["modes"], k_fixed, title)
        tables = [(f"delay (K={k_fixed})", fixed_k_table(everything, cfg["modes"], k_fixed))]
    env_steps = sum(r["env_steps"] for r in results)
    payload = {
        "config": {
            **{k: v for k, v in cfg.items() if k != "action_space"},
            "env": {"type": setup.env.type, "task": setup.env.task},
            "H": meta.horizon,
            "policy_type": meta.policy_type,
        },
        "checkpoint": meta.to_dict(),
        "machine": machine(),
        "throughput": {
            "wall_s": wall,
            "env_steps": env_steps,
            "env_steps_per_s": env_steps / max(wall, 1e-9),
        },
        "videos": video_paths,
        "results": everything,
    }
    write_json(out / "eval.json", payload)
    if cfg["json"]:
        write_json(cfg["json"], payload)
    for panel, text in tables:
        print(f"\n{name}, mean over {len(suites)} suite(s), panel {panel}:")
        print(text)
    print(f"\n{env_steps / max(wall, 1e-9):.0f} env steps/s, wall {wall:.1f} s")
    print(
        f"wrote {out / 'eval.json'}, {png}"
        + (f", {len(video_paths)} videos" if video_paths else "")
    )
    return 0
