"""Campaigns: many independent trials (lock-step flights, sweep chunks, tuning runs) on a pool
of workers — in this process, or on Ray (the optional `cluster` extra, imported only here and
only when asked for).

A trial is a pure function of its inputs: `task(context, item)` with `context` shared by all
of a campaign's trials (the mission and the pre-launch plan, shipped once per campaign) and
`item` naming the one trial (condition and seed). `--fast` flights are deterministic for a
seed and their kernels are per instance (no reduction across threads), so a trial flown on a
worker with one Taichi thread equals, bit for bit, the same trial flown serially on all
cores; the tests check it.

`RayPool` starts K actors (one CPU each); each initializes Taichi once, compiles its kernels
on its first trial and flies many. Results come back as they finish (`map` yields
`(index, result)`), so the caller streams logs and a progress bar and orders them at the
end. A worker that dies (killed, out of memory, a node lost) is restarted by Ray and its
trial retried, `retries` times; after that, or when a trial raises, the other trials still
run and then `map` raises `CampaignError` naming the lost trial: a trial is never dropped
silently, and one lost trial costs no other.

`tune` is successive halving over seeds (Jamieson & Talwalkar 2016; ASHA's synchronous
form): every configuration flies the first `min_seeds` seeds, the best 1/η by median final
error fly η times as many, until one is left or all seeds are flown. It is written on
this module's pools rather than Ray Tune: a trial here is a ~5 s flight, the resource is
the seed count, and the pools already give the retries and the ordering; Ray Tune would add
a scheduler, its own result folders and its own process model for the same search.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

#: What `--workers` without the extra prints (one line, exit 2).
INSTALL_HINT = (
    "--workers and --ray-address need Ray, the optional `cluster` extra: "
    'pip install -e ".[cluster]"'
)

#: Local Ray's shared-memory object store: trials return flight logs of ~0.1 MB.
OBJECT_STORE_BYTES = 256 * 2**20


class CampaignError(Exception):
    """A campaign that cannot run or lost a trial: one-line `message`, exit `code`."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.message, self.code = message, code


def import_ray():
    """The `ray` module, or CampaignError(INSTALL_HINT, 2) when the extra is not installed."""
    try:
        import ray
    except ImportError:
        raise CampaignError(INSTALL_HINT, 2) from None
    return ray


Task = Callable[[Any, Any], Any]


class Pool(Protocol):
    workers: int

    def map(
        self, task: Task, context: Any, items: Sequence, describe: Callable[[Any], str] = str
    ) -> Iterator[tuple[int, Any]]: ...

    def close(self) -> None: ...


class SerialPool:
    """The trials one after another in this process (its Taichi runtime, already started)."""

    workers = 1

    def map(
        self, task: Task, context: Any, items: Sequence, describe: Callable[[Any], str] = str
    ) -> Iterator[tuple[int, Any]]:
        for i, item in enumerate(items):
            yield i, task(context, item)

    def close(self) -> None:
        pass

    def __enter__(self) -> SerialPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Worker:
    """A Ray actor's body: Taichi on the CPU in f32 with `threads` threads, started once."""

    def __init__(self, threads: int, precision: str = "f32") -> None:
        import os

        os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
        from . import runtime

        runtime.init("cpu", precision, threads)  # type: ignore[arg-type]

    def run(self, task: Task, context: Any, item: Any) -> Any:
        return task(context, item)


class RayPool:
    """K Ray actors, one CPU and one Taichi thread each. `address` None starts a local Ray
    with `workers` CPUs; otherwise it joins that cluster (`workers` None: one actor per CPU
    of the cluster). Close it (or use it as a context manager) to end the actors."""

    def __init__(
        self,
        workers: int | None,
        address: str | None = None,
        retries: int = 2,
        precision: str = "f32",
    ) -> None:
        ray = import_ray()
        if address is not None:
            _probe_cluster(address)
        self.ray, self.retries = ray, retries
        self._started = not ray.is_initialized()
        if self._started:
            # ray.init replaces the SIGTERM handler with a bare sys.exit (exit 15, no message,
            # the CLI's cleanup skipped): the caller's is put back.
            on_term = signal.getsignal(signal.SIGTERM)
            try:
                if address is None:
                    # One process (its own Taichi) per worker: more than the machine's CPUs
                    # would only share them (4096 asked had started 4096 processes).
                    ray.init(
                        num_cpus=min(workers, os.cpu_count() or 1) if workers else None,
                        include_dashboard=False,
                        log_to_driver=False,
                        object_store_memory=OBJECT_STORE_BYTES,
                        configure_logging=False,
                    )
                else:
                    ray.init(address=address, log_to_driver=False, configure_logging=False)
            except (ConnectionError, RuntimeError, ValueError) as err:
                where = f"the Ray cluster at {address}" if address else "a local Ray"
                raise CampaignError(f"cannot start {where}: {str(err)[:120]}") from None
            finally:
                if on_term is not None and threading.current_thread() is threading.main_thread():
                    signal.signal(signal.SIGTERM, on_term)
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        # An actor beyond the cluster's CPUs is never scheduled: its trial would wait for ever.
        self.workers = min(workers or cpus, cpus)
        actor = ray.remote(num_cpus=1, max_restarts=retries, max_task_retries=retries)(_Worker)
        self.actors = [actor.remote(1, precision) for _ in range(self.workers)]

    def map(
        self, task: Task, context: Any, items: Sequence, describe: Callable[[Any], str] = str
    ) -> Iterator[tuple[int, Any]]:
        """Run task(context, item) for every item, one in flight per actor; yield
        (index, result) as each finishes. A lost trial does not stop the others: every
        trial that can run does (and reaches the caller), then CampaignError names the
        first lost one and how many were."""
        ray = self.ray
        shared = ray.put(context)
        queue = deque(enumerate(items))
        idle = list(self.actors)
        running: dict = {}
        lost: list[str] = []
        while queue or running:
            while queue and idle:
                actor = idle.pop()
                i, item = queue.popleft()
                running[actor.run.remote(task, shared, item)] = (i, item, actor)
            if not running:  # every worker is dead: what is left cannot run
                lost += [f"{describe(item)}: no worker left" for _, item in queue]
                break
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                i, item, actor = running.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayActorError as err:  # restarts used up: it stays dead
                    lost.append(
                        f"{describe(item)}: its worker died {self.retries + 1} times "
                        f"({type(err).__name__})"
                    )
                    continue
                except ray.exceptions.RayTaskError as err:
                    cause = err.as_instanceof_cause()
                    lost.append(f"{describe(item)} failed: {_last_line(cause)}")
                    idle.append(actor)
                    continue
                except ray.exceptions.RayError as err:  # its result lost, the node gone, OOM
                    lost.append(f"{describe(item)}: lost by Ray ({type(err).__name__})")
                    continue
                idle.append(actor)
                yield i, result
        if lost:
            more = f" ({len(lost)} of {len(items)} trials lost)" if len(lost) > 1 else ""
            raise CampaignError(lost[0] + more)

    def close(self) -> None:
        for a in getattr(self, "actors", []):
            self.ray.kill(a)
        self.actors = []
        if self._started and self.ray.is_initialized():
            self.ray.shutdown()

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Seconds to wait for a Ray cluster's head to accept a connection.
PROBE_TIMEOUT_S = 5.0


def _probe_cluster(address: str) -> None:
    """CampaignError unless the head at `address` ("host:port" or "ray://host:port") accepts
    a TCP connection: `ray.init` retries an address nobody listens on for ever."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        if address == "auto":  # Ray finds the local cluster, or says there is none
            return
        raise CampaignError(f"--ray-address {address}: give host:port (or ray://host:port)", 2)
    # The name lookup ignores the socket's timeout (a dead resolver blocks for its own
    # retries): it runs in a daemon thread (an executor's would hold the exit), given up on
    # after the same time.
    found: list = []

    def lookup() -> None:
        try:
            found.append(socket.getaddrinfo(host.strip("[]"), int(port), 0, socket.SOCK_STREAM))
        except OSError as err:
            found.append(err)

    worker = threading.Thread(target=lookup, daemon=True)
    worker.start()
    worker.join(PROBE_TIMEOUT_S)
    try:
        if not found:
            raise CampaignError(
                f"cannot reach the Ray cluster at {address}: no answer to the name lookup"
                f" in {PROBE_TIMEOUT_S:g} s"
            )
        if isinstance(found[0], OSError):
            raise found[0]
        family, kind, proto, _, addr = found[0][0]
        with socket.socket(family, kind, proto) as sock:
            sock.settimeout(PROBE_TIMEOUT_S)
            sock.connect(addr)
    except OSError as err:
        why = err.strerror or type(err).__name__
        raise CampaignError(f"cannot reach the Ray cluster at {address}: {why}") from None


def _last_line(err: BaseException) -> str:
    lines = [s for s in str(err).strip().splitlines() if s.strip()]
    return (lines[-1] if lines else type(err).__name__)[:160]


def open_pool(workers: int | None, address: str | None) -> RayPool | SerialPool:
    """A RayPool when `workers` or `address` is given, else the serial pool."""
    if workers is None and address is None:
        return SerialPool()
    return RayPool(workers, address)


def ordered(pool: Pool, task: Task, context: Any, items: Sequence, **kw: Any) -> list:
    """pool.map's results in the order of `items`."""
    out: list = [None] * len(items)
    for i, r in pool.map(task, context, items, **kw):
        out[i] = r
    return out


# --- the tasks a worker runs (module functions: Ray ships them by reference) ---------------


def fly_trial(context: tuple, item: tuple[str, int]):
    """One lock-step flight: context (mission, pre-launch plan), item (condition, seed) →
    flight.FlightLog, the same as `flight.fly(m, condition=, seed=, fast=True, plan=)`."""
    from .flight import fly

    m, plan = context
    condition, seed = item
    return fly(m, condition=condition, seed=seed, fast=True, plan=plan)


def sweep_chunk(context: tuple, item: tuple[str, np.ndarray]):
    """A state slice of `vpm plan --sweep` over some of its points: context (mission, plan,
    FD gains), item (state name, values) → perching.Sweep for those points (its rollouts are
    per instance, so a chunk's rows equal the whole sweep's)."""
    from . import perching, scenarios

    m, plan, fd_gains = context
    state, values = item
    sim = scenarios.simulator_for(m)
    planner = perching.PerchPlanner(sim, m.perch_settings())
    base = sim.initial_state(np.asarray(m.simulation.initial_state, float))
    ring = perching.ring_from(m.disturbance, sim.dt)
    return perching.sweep_initial_state(
        planner, base, plan, fd_gains, state, np.asarray(values), ring
    )


def merge_sweeps(parts: Sequence):
    """One perching.Sweep from chunks of one state slice in the order of their points."""
    from .perching import Sweep

    first = parts[0]
    if any(p.state != first.state for p in parts):
        raise ValueError("merge_sweeps: chunks of different state slices")

    def cat(name: str) -> dict[str, np.ndarray]:
        return {
            k: np.concatenate([getattr(p, name)[k] for p in parts]) for k in getattr(first, name)
        }

    return Sweep(
        first.state,
        np.concatenate([p.values for p in parts]),
        first.nominal,
        first.tolerance,
        cat("cost"),
        cat("error"),
        cat("tracking"),
        cat("traj"),
    )


def sweep_chunks(values: np.ndarray, workers: int) -> list[np.ndarray]:
    """The sweep's points in `workers` contiguous chunks (none empty)."""
    return [c for c in np.array_split(np.asarray(values), max(1, workers)) if len(c)]


def plan_task(context: None, m) -> Any:
    """The pre-launch plan of mission m (flight.offline_plan)."""
    from . import flight, perching, scenarios

    return flight.offline_plan(
        m, perching.PerchPlanner(scenarios.simulator_for(m), m.perch_settings())
    )


def error_task(context: None, item: tuple) -> tuple[float, str | None]:
    """One tuning flight: item (mission, plan, condition, seed) → (final error [m], why it
    aborted or its planner failed, if either)."""
    from .flight import FlightInterrupted, fly

    m, plan, condition, seed = item
    log = fly(m, condition=condition, seed=seed, fast=True, plan=plan, record_wake=False)
    if log.interrupted == "SIGINT":  # the search's, not a flight's outcome
        raise KeyboardInterrupt
    if log.interrupted is not None:
        raise FlightInterrupted(log.interrupted)
    return log.final_error, log.aborted or log.planner_fault


# --- tuning ---------------------------------------------------------------------------------


def parse_grid(specs: Iterable[str]) -> dict[str, list]:
    """`section.key=[v1, v2]` or `section.key=v1,v2` (YAML values) → {"section.key": [...]}.
    ValueError with the spec at fault."""
    import yaml

    from .missions import load_yaml

    grid: dict[str, list] = {}
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip()
        if not sep or key.count(".") != 1 or not values.strip():
            raise ValueError(f"--grid {spec!r}: expected section.key=[v1, v2, ...]")
        text = values.strip()
        if not text.startswith("["):
            text = f"[{text}]"
        try:
            parsed = load_yaml(text)
        except yaml.YAMLError:
            raise ValueError(f"--grid {spec!r}: the values are not a YAML list") from None
        if not isinstance(parsed, list) or not parsed:
            raise ValueError(f"--grid {spec!r}: the values are not a YAML list")
        if key in grid:
            raise ValueError(f"--grid {key}: given twice (put all its values in one list)")
        if key == "sitl.ideal":  # it fills the world's settings the mission left unset, and
            # a grid point sets them all: write the ideal mission as a file instead
            raise ValueError("--grid sitl.ideal: not a setting to search; fly an ideal mission")
        grid[key] = parsed
    return grid


def configurations(grid: dict[str, list], samples: int | None, seed: int = 0) -> list[dict]:
    """The grid's product as override dicts; `samples` < its size: that many drawn at random
    without replacement (fixed `seed`), in grid order."""
    keys = list(grid)
    combos = [dict(zip(keys, vs, strict=True)) for vs in itertools.product(*grid.values())]
    if samples is not None and samples < len(combos):
        pick = np.random.default_rng(seed).choice(len(combos), samples, replace=False)
        combos = [combos[i] for i in sorted(pick)]
    return combos


def with_overrides(data: dict, overrides: dict) -> dict:
    """A mission's model_dump with `section.key` values replaced (a copy)."""
    out = json.loads(json.dumps(data))
    for dotted, value in overrides.items():
        section, key = dotted.split(".")
        if out.get(section) is None:
            out[section] = {}
        if not isinstance(out[section], dict):
            raise ValueError(f"--grid {dotted}: {section} is not a section")
        out[section][key] = value
    return out


def plan_key(m) -> str:
    """What a pre-launch plan depends on: configurations with equal keys share one plan."""
    d = m.model_dump(mode="json")
    keep = {k: d[k] for k in ("glider", "model", "simulation", "planner", "policy")}
    keep["link_latency_s"] = d["controller"]["link_latency_s"]
    return json.dumps(keep, sort_keys=True)


def _median_worst(errors: list[float]) -> float:
    """Median with NaN read as +inf (inf when there is nothing)."""
    e = [v if math.isfinite(v) else math.inf for v in errors]
    return float(np.median(e)) if e else math.inf


@dataclass
class TuneTrial:
    """One configuration: its overrides, the seeds it flew and their final errors [m]."""

    index: int
    overrides: dict
    errors: dict[int, float] = field(default_factory=dict)  # seed -> final error [m]
    aborted: int = 0
    rung: int = 0  # the last rung it reached
    holdout: list[float] | None = None

    @property
    def median(self) -> float:
        """Median final error over the seeds flown, a flight with none (aborted on its first
        frame) counted as infinitely far: a configuration that mostly aborts ranks last."""
        return _median_worst(list(self.errors.values()))

    @property
    def holdout_median(self) -> float | None:
        """The held-apart seeds' median, the same way (None: none flown)."""
        return _median_worst(self.holdout) if self.holdout else None

    @property
    def flown_errors(self) -> list[float]:
        """The tuning seeds' final errors (a flight aborted on its first frame has none)."""
        return [v for v in self.errors.values() if math.isfinite(v)]

    def row(self) -> dict:
        return {
            "config": self.index,
            "overrides": self.overrides,
            "rung": self.rung,
            "seeds": len(self.errors),
            "median_m": self.median,
            "mean_m": float(np.mean(e)) if (e := self.flown_errors) else None,
            "aborted": self.aborted,
            "holdout_median_m": self.holdout_median,
        }


def successive_halving(
    trials: list[TuneTrial],
    seeds: Sequence[int],
    evaluate: Callable[[list[tuple[int, int]]], dict[tuple[int, int], tuple[float, str | None]]],
    min_seeds: int,
    eta: int = 2,
) -> TuneTrial:
    """Rung r flies the survivors on the first min_seeds·ηʳ seeds (only the seeds they have
    not flown), ranks them by median final error (ties: grid order) and keeps the best 1/η;
    it stops when one survives or every seed is flown. `evaluate([(config, seed)])` →
    {(config, seed): (error, abort)}. Returns the best; every trial keeps its rung."""
    alive = list(trials)
    n = min(min_seeds, len(seeds))
    rung = 0
    while True:
        todo = [(t.index, s) for t in alive for s in seeds[:n] if s not in t.errors]
        by_index = {t.index: t for t in alive}
        for (ci, s), (err, aborted) in evaluate(todo).items():
            by_index[ci].errors[s] = err
            by_index[ci].aborted += aborted is not None
        for t in alive:
            t.rung = rung
        alive.sort(key=lambda t: (t.median, t.index))
        if len(alive) == 1 or n >= len(seeds):
            return alive[0]
        alive = alive[: max(1, math.ceil(len(alive) / eta))]
        n = min(len(seeds), n * eta)
        rung += 1
