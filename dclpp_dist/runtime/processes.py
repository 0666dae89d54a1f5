"""Process entry points: the learner process and an actor process over Zenoh.

Each opens its Zenoh session inside the process (never inherited through fork), installs
SIGINT/SIGTERM handlers that ask the loop to stop, and closes everything on the way out.
"""

from __future__ import annotations

import logging
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from dclpp_dist.config import Config, config_from_dict
from dclpp_dist.runtime import wiring

log = logging.getLogger("dclpp.process")

IDLE_SLEEP_S = 0.002
FLUSH_BEFORE_CLOSE_S = 0.5
CONNECT_TRY_MS = 5_000
"""One try of an actor's connection [ms]: between tries it checks for a stop signal and says
that it still cannot reach its endpoint."""
UNREACHABLE_NOTICE_EVERY_S = 30.0
"""An actor that cannot reach its endpoint says so at once, then this often [s] (an actor
started before the router, pointed at the wrong host, or refused by the router's users)."""


class StopFlag:
    """Set by SIGINT/SIGTERM; the loops check it between rounds."""

    def __init__(self) -> None:
        self.stopped = False
        self.signal_name = ""

    def install(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum, _frame) -> None:
        # The first signal is the user's: Ctrl-C reaches every process of the terminal's group
        # as SIGINT, then the supervisor's SIGTERM follows; the later one must not rename it.
        if not self.stopped:
            self.signal_name = signal.Signals(signum).name
        self.stopped = True

    def describe(self) -> str:
        """The stopping signal as a user reads it: "SIGINT (Ctrl-C)" or "SIGTERM"."""
        return "SIGINT (Ctrl-C)" if self.signal_name == "SIGINT" else self.signal_name

    def __call__(self) -> bool:
        return self.stopped

    @staticmethod
    def ignore_from_now() -> None:
        """Ignore SIGINT/SIGTERM for the rest of the process: it is stopping already, and the
        interpreter's shutdown restores the default handlers, so a repeated SIGTERM would end it
        with -15 after a clean stop."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)


@dataclass(frozen=True)
class Endpoints:
    """Where the learner listens / connects, and an optional Zenoh config file."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: str = ""


def open_bus(mode: str, endpoints: Endpoints, cfg: Config, connect_timeout_ms: int = -1):
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    return ZenohBus.open(
        mode,
        listen=endpoints.listen,
        connect=endpoints.connect,
        config_file=endpoints.zenoh_config or None,
        wait_before_close_ms=cfg.transport.wait_before_close_ms,
        connect_timeout_ms=connect_timeout_ms,
    )


def open_client_until_reached(
    endpoints: Endpoints,
    cfg: Config,
    stop,
    who: str,
    try_ms: int = CONNECT_TRY_MS,
    notice_every_s: float = UNREACHABLE_NOTICE_EVERY_S,
):
    """A client bus once `endpoints` answer; None if `stop()` came first. While they do not, it
    says so on stderr at once and every `notice_every_s`, naming the endpoint and the causes a
    user can fix (a client that waits inside Zenoh's open says nothing, forever)."""
    from dclpp_dist.transport.bus import BusError

    where = ",".join(endpoints.connect) or "the local network (scouting)"
    started = time.monotonic()
    said_at = None
    while not stop():
        try:
            return open_bus("client", endpoints, cfg, connect_timeout_ms=try_ms)
        except BusError as exc:
            if "Unable to connect" not in str(exc):
                raise
        now = time.monotonic()
        if said_at is None or now - said_at >= notice_every_s:
            said_at = now
            auth = f", or it refused this {who}'s user/password" if endpoints.zenoh_config else ""
            log.warning(
                "%s cannot reach %s (%.0f s so far): nothing listens there yet%s; retrying",
                who,
                where,
                now - started,
                auth,
            )
    return None


def learner_main(
    cfg_dict: dict,
    run_dir: str,
    endpoints: Endpoints,
    *,
    resume: bool = False,
    secret: bytes | None = None,
    credentials=None,
    progress_every_s: float = 10.0,
    log_level: str = "INFO",
    collect_only: bool = False,
    local_actors: int = 0,
) -> int:
    """Run the learner until the run's env steps are reached or a signal arrives.

    `collect_only` (benchmarks only): insert transitions, never update, never pause actors.
    `local_actors`: actor processes on this machine, each left a core by the default threads.
    """
    stop = StopFlag().install()  # first: a signal during the imports below must not kill us
    from dclpp_dist.errors import UserError
    from dclpp_dist.runtime.run_lock import lock_run_dir

    wiring.setup_logging(log_level)
    cfg = config_from_dict(cfg_dict)
    run_dir_p = Path(run_dir)
    try:
        # Before anything in the run directory is touched: one learner per run directory.
        run_lock = lock_run_dir(run_dir_p)
    except UserError as exc:
        print(f"dclpp-dist: error: {exc}", file=sys.stderr, flush=True)
        return 2
    try:
        return _learn(
            cfg,
            run_dir_p,
            endpoints,
            stop,
            resume=resume,
            secret=secret,
            credentials=credentials,
            progress_every_s=progress_every_s,
            collect_only=collect_only,
            local_actors=local_actors,
        )
    finally:
        run_lock.release()


def _learn(
    cfg: Config,
    run_dir_p: Path,
    endpoints: Endpoints,
    stop,
    *,
    resume: bool,
    secret: bytes | None,
    credentials,
    progress_every_s: float,
    collect_only: bool,
    local_actors: int,
) -> int:
    from dclpp_dist.runtime.learner_node import LearnerNode
    from dclpp_dist.runtime.lineage import take_epoch
    from dclpp_dist.runtime.resume import restore_learner
    from dclpp_dist.runtime.serial import progress_line

    wiring.write_run_config(cfg, run_dir_p)
    import torch

    threads = wiring.learner_threads(cfg, local_actors)
    torch.set_num_threads(threads)
    learner = wiring.make_learner(cfg)
    replay = wiring.make_replay(cfg, run_dir_p)
    counters = restore_learner(run_dir_p, cfg, learner, replay) if resume else None
    # Recorded before anything is published: the next incarnation starts above it.
    epoch = take_epoch(run_dir_p, (counters or {}).get("learner_epoch"))
    bus = open_bus("peer", endpoints, cfg)
    node = LearnerNode(
        cfg,
        bus,
        learner,
        replay,
        wiring.make_limiter(cfg),
        run_dir_p,
        secret=secret,
        credentials=credentials,
        counters=counters,
        scalar_logger=wiring.make_scalar_logger(cfg, run_dir_p),
        collect_only=collect_only,
        ingest_thread=cfg.transport.ingest_thread,
        epoch=epoch,
    )
    log.info(
        "learner listening on %s (run %s, variant %s, device %s, %d torch threads: %s)",
        ",".join(endpoints.listen) or "-",
        cfg.run.run_id,
        cfg.observation.variant,
        cfg.sac.device,
        threads,
        "sac.threads" if cfg.sac.threads else wiring.describe_learner_threads(local_actors),
    )
    wiring.append_run_log(
        run_dir_p,
        "start",
        mode="learner",
        resume=resume,
        env_steps=node.env_steps,
        updates=learner.updates,
    )
    started = last = time.monotonic()
    crash: BaseException | None = None
    try:
        while not node.finished and not stop():
            if not node.poll():
                time.sleep(IDLE_SLEEP_S)
            if time.monotonic() - last >= progress_every_s:
                last = time.monotonic()
                print(progress_line(node, started), file=sys.stderr, flush=True)
    except BaseException as exc:
        crash = exc
        raise
    finally:
        path = finish_learner(
            node,
            bus,
            run_dir_p,
            crash,
            linger_s=cfg.transport.linger_s,
            should_stop=stop,
            stop_signal=stop.signal_name,
        )
    stop.ignore_from_now()
    print(progress_line(node, started), file=sys.stderr, flush=True)
    if node.failed is not None:
        return 1
    why = f"stopped by {stop.describe()}" if stop() else "finished"
    log.info("learner %s; final checkpoint %s", why, path)
    return 0


def _describe(exc: BaseException) -> str:
    cause = exc.__cause__ or exc.__context__
    text = f"{type(exc).__name__}: {exc}"
    return f"{text} ({type(cause).__name__}: {cause})" if cause is not None else text


def finish_learner(
    node,
    bus,
    run_dir: Path,
    crash: BaseException | None = None,
    flush_s=FLUSH_BEFORE_CLOSE_S,
    linger_s: float = 0.0,
    should_stop=lambda: False,
    stop_signal: str = "",
) -> Path | None:
    """The learner's shutdown: the last drain, the final checkpoint, control and status, the
    linger of a finished run (`LearnerNode.linger`, up to `linger_s`), the bus closed, the
    run-log entry; each runs even when an earlier one or the loop (`crash`) failed, e.g. the
    ingest thread died. The entry's `stopped_by` is `stop_signal` (the signal that stopped the
    loop), else "finished" or "error". Returns the final checkpoint's path (None if none)."""
    problems = [] if crash is None else [f"the learner crashed: {_describe(crash)}"]
    node.ending = True  # actors leaving from here on are the run's end, not a loss
    path = None
    try:
        try:
            node.drain()
        except Exception as exc:
            problems.append(f"the last drain failed: {_describe(exc)}")
            log.error("%s; closing without it", problems[-1])
        try:
            path = node.finish(final_checkpoint=True)
            if crash is None:  # actors cut off at the end hear it when they return
                node.linger(linger_s, should_stop)
        except Exception as exc:
            problems.append(f"closing the learner failed: {_describe(exc)}")
            log.exception("%s", problems[-1])
        finally:
            try:
                node.withdraw()
            except Exception as exc:
                problems.append(f"leaving the bus failed: {_describe(exc)}")
                log.exception("%s", problems[-1])
        # The last control (run finished?) and status are reliable puts: let them leave.
        time.sleep(flush_s)
    finally:
        try:
            bus.close()
        except Exception:
            log.exception("closing the bus failed")
        if node.failed:
            event, reason = "failed", node.failed
        else:
            event, reason = ("crashed", "; ".join(problems)) if problems else ("stop", None)
        wiring.append_run_log(
            run_dir,
            event,
            mode="learner",
            env_steps=node.env_steps,
            updates=node.learner.updates,
            wall_time_s=round(node.wall_time_s, 1),
            reason=reason,
            stopped_by=stop_signal or ("finished" if getattr(node, "finished", False) else "error"),
        )
    return path


def actor_entry(*args, **kwargs) -> None:
    """`actor_main` as a process target: its return value becomes the exit code."""
    code = actor_main(*args, **kwargs)
    if code:
        sys.exit(code)


def actor_main(
    cfg_dict: dict,
    actor_id: int | None,
    endpoints: Endpoints,
    *,
    secret: bytes | None = None,
    credentials=None,
    log_level: str = "INFO",
    holder: str | None = None,
    predecessor: str | None = None,
) -> int:
    """Run one actor until a signal arrives or the learner says the run finished (exit 0).

    It waits for, and outlives, any learner that did not finish the run. `actor_id` None: an id
    drawn collision-free once the run is reachable; an explicit id held by another process of
    the run is refused (one line on stderr, exit 2). `holder`: this process's liveliness holder
    (None: a new one); `predecessor`: the holder of the process this one restarts, whose token
    it waits out (`identity.claim_actor_id`). Every process plays a task stream of its own.
    """
    stop = StopFlag().install()
    wiring.set_actor_threads()
    from dclpp_dist.runtime.actor_node import ActorNode
    from dclpp_dist.runtime.credit import FIRST_WINDOW_CHUNKS
    from dclpp_dist.runtime.identity import (
        EXIT_ID_TAKEN,
        IdTaken,
        claim_actor_id,
        new_holder,
        new_task_stream,
    )
    from dclpp_dist.transport.keys import Keys

    wiring.setup_logging(log_level)
    cfg = config_from_dict(cfg_dict)
    bus = open_client_until_reached(endpoints, cfg, stop, "actor")
    if bus is None:
        return 0
    try:
        claim = claim_actor_id(
            bus,
            Keys(cfg.run.run_id),
            actor_id,
            holder or new_holder(),
            predecessor=predecessor,
            stop=stop,
        )
    except IdTaken:
        print(
            f"dclpp-dist: actor id {actor_id} is already alive in run {cfg.run.run_id}; "
            f"give this machine another --actor-id-base, or leave it out",
            file=sys.stderr,
            flush=True,
        )
        bus.close()
        return EXIT_ID_TAKEN
    if claim is None:
        bus.close()
        return 0
    actor_id = claim.actor_id
    actor = wiring.make_actor(cfg, actor_id, task_stream=new_task_stream())
    node = ActorNode(
        cfg.run.run_id,
        bus,
        actor,
        status_every_s=cfg.transport.status_every_s,
        secret=secret,
        credentials=credentials,
        learner_silent_s=cfg.transport.learner_silent_s,
        credit_chunks=FIRST_WINDOW_CHUNKS,  # the learner's grants are transport.credit_chunks
        endpoint=",".join(endpoints.connect) or "the local network (scouting)",
        alive_token=claim.token,
    )
    log.info("actor %d connected to %s", actor_id, ",".join(endpoints.connect))
    try:
        while not stop() and not node.run_finished:
            if not node.poll():
                time.sleep(IDLE_SLEEP_S)
    finally:
        node.close()
        stop.ignore_from_now()
        if node.run_finished:
            log.info("actor %d: the run finished; exiting", actor_id)
        # Closing the session at once can discard the last chunk and status still queued.
        time.sleep(FLUSH_BEFORE_CLOSE_S)
        bus.close()
    return 0
