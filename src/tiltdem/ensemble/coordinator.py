"""Many runs advanced together: each run's protocol in its own thread, their steps in shared launches.

Every run of an ensemble is an ordinary ``Experiment`` (the whole protocol: the shared initial
state, its extraction stream, the adaptive interval, measurements, outputs, checkpoints), run in a
thread of its own, whose scene has ``Ensemble.stepper`` as its ``Scene.stepper``. When a run asks its
scene for steps, the stepper queues the request and waits; once every member run is waiting (or
stepping on the CPU), one thread packs all queued requests into one launch (``batch.advance_round``),
and each run continues, on the host, when its request is done. Runs at rest end their intervals on
their own clocks (the adaptive interval per replica), finished runs leave, and ``run_ensemble``
starts a pending run in the freed place.

Steps the device does not do (``batch.device_eligible``: the shake, sleeping spheres, the energy
balance) run on the CPU in the run's own thread without waiting for the others.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

from . import batch as B


class EnsembleStopped(KeyboardInterrupt):
    """Raised in a run's thread by ``Ensemble.stop()``: the run ends as interrupted (its partial
    folder and checkpoint kept, as a Ctrl-C leaves a CPU run)."""


@dataclass
class _Request:
    scene: Any
    left: int
    done: int = 0
    why: int = B.OK
    detail: int = 0
    finished: bool = False
    error: BaseException | None = None


@dataclass
class EnsembleStats:
    """What the ensemble did: launches, replica-launches, device and CPU steps."""

    device_particle_steps: int = 0
    cpu_steps: int = 0
    widths: list[int] = field(default_factory=list)  # replicas per launch

    @property
    def launches(self) -> int:
        return len(self.widths)

    @property
    def replica_launches(self) -> int:
        return sum(self.widths)


class Ensemble:
    """The meeting point of the runs that step together (one per device; thread-safe)."""

    def __init__(self, threads_per_block: int = 128, advance_round=None):
        self.threads_per_block = int(threads_per_block)
        # one launch: (scenes, steps, threads per block) -> [(done, why, detail)]; by default on the
        # device, packing into host buffers this ensemble keeps (batch.Launcher)
        self._advance_round = advance_round if advance_round is not None else B.Launcher()
        self._cond = threading.Condition()
        self._members = 0
        self._away = 0  # members stepping on the CPU: the others do not wait for them
        self._waiting: list[_Request] = []
        self._stopped = False
        self.stats = EnsembleStats()

    @property
    def stopped(self) -> bool:
        return self._stopped

    def stop(self) -> None:
        """Stop every member run at its next request for steps (``EnsembleStopped``), and the waiting ones now."""
        with self._cond:
            self._stopped = True
            for q in self._waiting:
                q.error, q.finished = EnsembleStopped("the ensemble was stopped"), True
            self._waiting.clear()
            self._cond.notify_all()

    @contextlib.contextmanager
    def member(self) -> Iterator[None]:
        """The calling thread takes part while inside (a run's whole life)."""
        with self._cond:
            self._members += 1
        try:
            yield
        finally:
            with self._cond:
                self._members -= 1
                self._cond.notify_all()

    def stepper(self, scene, n_steps: int) -> tuple[int, int, int]:
        """``Scene.stepper``: ``n_steps`` steps of ``scene``, on the device with the other members'."""
        if self._stopped:
            raise EnsembleStopped("the ensemble was stopped")
        if not B.device_eligible(scene, n_steps):
            with self._cond:
                self._away += 1
                self._cond.notify_all()
            try:
                done, why, detail = scene.run_steps_cpu(n_steps)
            finally:
                with self._cond:
                    self._away -= 1
            with self._cond:
                self.stats.cpu_steps += int(done)
            return done, why, detail
        req = _Request(scene, int(n_steps))
        with self._cond:
            if self._stopped:  # stopped since the check above
                raise EnsembleStopped("the ensemble was stopped")
            self._waiting.append(req)
            self._cond.notify_all()
            while not req.finished:
                if self._waiting and len(self._waiting) + self._away >= self._members:
                    self._launch_locked()
                else:
                    self._cond.wait()
        if req.error is not None:
            raise req.error
        return req.done, req.why, req.detail

    def _launch_locked(self) -> None:
        """One launch for every queued request (called with the lock held, every member waiting or away)."""
        reqs = list(self._waiting)
        try:
            out = self._advance_round([q.scene for q in reqs], [q.left for q in reqs], self.threads_per_block)
        except BaseException as exc:  # every run of the launch fails with it, none waits forever
            for q in reqs:
                q.error, q.finished = exc, True
            self._waiting.clear()
            self._cond.notify_all()
            return
        self.stats.widths.append(len(reqs))
        for q, (done, why, detail) in zip(reqs, out):
            q.left -= done
            q.done += done
            q.why, q.detail = why, detail
            self.stats.device_particle_steps += done * q.scene.n_spheres
            if why != B.OK or q.left <= 0:
                q.finished = True
                self._waiting.remove(q)
        self._cond.notify_all()


def run_ensemble(items: Iterable[Any], run: Callable[[Any, Callable], Any], replicas: int,
                 ensemble: Ensemble | None = None) -> list[tuple[Any, Any, BaseException | None]]:
    """``run(item, stepper)`` for every item, ``replicas`` at a time, their steps shared in launches
    of ``ensemble`` (a new one by default). Returns (item, result, error) in completion order."""
    ens = ensemble or Ensemble()
    todo: queue.Queue = queue.Queue()
    for it in items:
        todo.put(it)
    results: list[tuple[Any, Any, BaseException | None]] = []
    lock = threading.Lock()

    def worker() -> None:
        while not ens.stopped:  # a stopped ensemble starts no pending run
            try:
                it = todo.get_nowait()
            except queue.Empty:
                return
            with ens.member():
                try:
                    res, err = run(it, ens.stepper), None
                except BaseException as exc:  # recorded; the other runs go on
                    res, err = None, exc
            with lock:
                results.append((it, res, err))

    threads = [threading.Thread(target=worker, daemon=True) for _ in range(max(1, int(replicas)))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results
