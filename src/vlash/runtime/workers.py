"""Where inference runs: inline (simulated delay), a background thread, or a child process.

All workers share one protocol: `submit` a request, `poll` for finished results without
blocking, `close` always. A policy that raises comes back as a result carrying the
traceback; a process that dies is detected at the next poll. None of these ever blocks the
control loop for longer than a queue operation.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from vlash.runtime.errors import InferenceTimeoutError, WorkerDiedError
from vlash.runtime.interfaces import (
    ChunkPolicy,
    InferenceRequest,
    InferenceResult,
    PolicySpec,
    StagedChunkPolicy,
    Worker,
)
from vlash.runtime.lifetime import die_with_parent

PolicyFactory = Callable[[], ChunkPolicy]
"""A picklable zero-argument callable that builds the policy (for process workers)."""


def _run_policy(policy: ChunkPolicy, req: InferenceRequest) -> InferenceResult:
    """One policy call, timed; per-stage times too when the policy reports them."""
    t0 = time.perf_counter()
    try:
        if isinstance(policy, StagedChunkPolicy):
            out, stages = policy.infer_staged(req.observation, req.rtc)
            chunk = np.asarray(out)
            t1 = time.perf_counter()
            return InferenceResult(req.request_id, chunk, None, t0, t1, dict(stages))
        chunk = np.asarray(policy.infer(req.observation, req.rtc))
        return InferenceResult(req.request_id, chunk, None, t0, time.perf_counter())
    except Exception:
        return InferenceResult(
            req.request_id, None, traceback.format_exc(), t0, time.perf_counter()
        )


class SimulatedDelayWorker:
    """Runs the policy at submit time and releases the result exactly `delay_steps` ticks later.

    This is the simulated clock's notion of latency: deterministic, independent of how long
    the computation really took, and batched over however many envs the robot has.
    """

    kind = "sim"
    releases_by_tick = True
    """Results come out at ticks of a simulated clock (also when the delay varies)."""

    def __init__(
        self,
        policy: ChunkPolicy,
        delay_steps: int,
        delay_sampler: Callable[[], int] | None = None,
    ):
        """delay_sampler: each inference's delay in ticks drawn from it (`vlash.sim.latency`)
        instead of `delay_steps`; the engine then measures the delays, as in real time."""
        if delay_steps < 0:
            raise ValueError(f"delay_steps must be >= 0, got {delay_steps}")
        self.policy = policy
        self.delay_steps = int(delay_steps)
        self.delay_sampler = delay_sampler
        self.spec = PolicySpec.of(policy)
        self._pending: list[tuple[int, InferenceResult]] = []
        self.delays: list[int] = []
        """The delay of every inference submitted (ticks)."""

    @property
    def simulated_delay_steps(self) -> int | None:
        """The fixed delay; None when it is drawn per inference (the engine measures it)."""
        return self.delay_steps if self.delay_sampler is None else None

    def submit(self, req: InferenceRequest) -> None:
        d = self.delay_steps if self.delay_sampler is None else int(self.delay_sampler())
        if d < 0:
            raise ValueError(f"the delay sampler drew {d} < 0 ticks")
        self.delays.append(d)
        self._pending.append((req.tick + d, _run_policy(self.policy, req)))

    def poll(self, tick: int) -> list[InferenceResult]:
        ready = [r for t, r in self._pending if t <= tick]
        self._pending = [(t, r) for t, r in self._pending if t > tick]
        return ready

    def close(self) -> None:
        self._pending.clear()


def pin_current_thread(cpus: set[int] | None) -> None:
    """Restrict the calling thread to `cpus` (Linux; a no-op elsewhere or for None).

    Keeping inference and the control loop on different cores stops them from preempting
    each other, which is most of the control jitter on a small machine."""
    if cpus and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(cpus))


class ThreadWorker:
    """A background thread. Cheap to start; shares the GIL with the control loop, so a
    policy that holds the GIL (pure-Python work) adds control jitter; torch ops release it."""

    kind = "thread"
    simulated_delay_steps = None

    def __init__(self, policy: ChunkPolicy, *, cpus: set[int] | None = None):
        self.spec = PolicySpec.of(policy)
        self._policy = policy
        self._cpus = cpus
        self._requests: queue.Queue[InferenceRequest | None] = queue.Queue()
        self._results: queue.Queue[InferenceResult] = queue.Queue()
        self._thread = threading.Thread(target=self._loop, name="vlash-inference", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        pin_current_thread(self._cpus)
        while (req := self._requests.get()) is not None:
            self._results.put(_run_policy(self._policy, req))

    def submit(self, req: InferenceRequest) -> None:
        if not self._thread.is_alive():
            raise WorkerDiedError("the inference thread is not running")
        self._requests.put(req)

    def poll(self, tick: int) -> list[InferenceResult]:
        out = []
        while True:
            try:
                out.append(self._results.get_nowait())
            except queue.Empty:
                return out

    def close(self, timeout_s: float = 2.0) -> None:
        self._requests.put(None)
        # A policy stuck in a native call cannot be interrupted; the thread is a daemon, so
        # it never keeps the interpreter alive.
        self._thread.join(timeout_s)


def _process_main(
    factory: PolicyFactory, requests, results, num_threads, cpus, parent: int
) -> None:
    die_with_parent(parent)  # a killed `vlash run` leaves no process blocked on the queue
    pin_current_thread(cpus)
    if num_threads is not None:
        try:
            import torch

            torch.set_num_threads(num_threads)
        except ImportError:
            pass
    try:
        policy = factory()
        results.put(("ready", PolicySpec.of(policy)))
    except BaseException:
        results.put(("failed", traceback.format_exc()))
        return
    while (req := requests.get()) is not None:
        results.put(("result", _run_policy(policy, req)))


class ProcessWorker:
    """A child process (spawned, so CPU inference cannot starve the control loop of the GIL).

    The policy is built in the child from a picklable factory; its spec comes back first.
    Data crosses a local pipe only (never a network socket). `num_threads` caps torch's
    intra-op threads in the child (None: leave torch alone, and do not import it); `cpus`
    pins the child to those cores.
    """

    kind = "process"
    simulated_delay_steps = None

    def __init__(
        self,
        factory: PolicyFactory,
        *,
        num_threads: int | None = 1,
        cpus: set[int] | None = None,
        start_timeout_s: float = 120.0,
    ):
        ctx = mp.get_context("spawn")
        self._requests = ctx.Queue()
        self._results = ctx.Queue()
        self._proc = ctx.Process(
            target=_process_main,
            args=(factory, self._requests, self._results, num_threads, cpus, os.getpid()),
            name="vlash-inference",
            daemon=True,
        )
        self._proc.start()
        self.spec: PolicySpec = self._wait_ready(start_timeout_s)

    def _wait_ready(self, timeout_s: float) -> PolicySpec:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                tag, payload = self._results.get(timeout=0.1)
            except queue.Empty:
                if not self._proc.is_alive():
                    self.close()
                    raise WorkerDiedError(
                        f"inference process exited with code {self._proc.exitcode} while starting"
                    ) from None
                continue
            if tag == "ready":
                return payload
            self.close()
            raise WorkerDiedError(
                f"building the policy in the inference process failed:\n{payload}"
            )
        self.close()
        raise InferenceTimeoutError(f"inference process not ready after {timeout_s:.0f} s")

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def submit(self, req: InferenceRequest) -> None:
        self._check_alive()
        self._requests.put(req)

    def _check_alive(self) -> None:
        if not self._proc.is_alive():
            raise WorkerDiedError(f"inference process died (exit code {self._proc.exitcode})")

    def poll(self, tick: int) -> list[InferenceResult]:
        out = []
        while True:
            try:
                _, res = self._results.get_nowait()
                out.append(res)
            except queue.Empty:
                break
        if not out:
            self._check_alive()
        return out

    def close(self, timeout_s: float = 2.0) -> None:
        if self._proc.is_alive():
            with contextlib.suppress(ValueError, OSError):
                self._requests.put(None)
            self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(1.0)
        for q in (self._requests, self._results):
            q.cancel_join_thread()
            q.close()


def make_worker(kind: str, policy: Any, *, delay_steps: int = 0, **kw) -> Worker:
    """kind: 'sim' (policy instance, simulated delay), 'thread' (instance), 'process' (factory)."""
    if kind == "sim":
        return SimulatedDelayWorker(policy, delay_steps)
    if kind == "thread":
        return ThreadWorker(policy, **kw)
    if kind == "process":
        return ProcessWorker(policy, **kw)
    raise ValueError(f"unknown worker kind {kind!r}; valid: 'sim', 'thread', 'process'")
