"""Learner node: updates without a host sync, metrics read only when they are logged."""

import math

import pytest
import torch

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.config import load_config
from dclpp_dist.learning.learner import Learner
from dclpp_dist.runtime.learner_node import LOG_EVERY_UPDATES
from dclpp_dist.transport.local_bus import LocalBus
from tests.runtime_helpers import make_learner_node

TINY = [
    "model.encoder_channels=[8]",
    "model.hidden_width=16",
    "model.n_hidden_layers=1",
    "sac.batch_size=16",
    "replay.capacity=1000",
    "run.checkpoint_every_env_steps=1000000",
    "run.env_steps=1000000",
]


class CountingLearner(Learner):
    """A real learner that counts how often its metrics are read (a host sync on CUDA)."""

    metric_reads = 0

    def last_metrics(self):
        self.metric_reads += 1
        return super().last_metrics()


class ScalarRecorder:
    def __init__(self) -> None:
        self.logged: list[tuple[str, float, int]] = []

    def log_scalar(self, name, value, step):
        self.logged.append((name, value, step))


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_poll_updates_without_reading_metrics_between_logs(tmp_path):
    cfg = load_config([], TINY).checked()
    torch.manual_seed(0)
    learner = CountingLearner(cfg.model, cfg.sac, cfg.observation.variant)
    bus = LocalBus()
    recorder = ScalarRecorder()
    node = make_learner_node(cfg, bus, tmp_path, learner=learner, scalar_logger=recorder)
    try:
        node.replay.extend(synthetic_transitions(250, cfg.observation.variant))
        node.env_steps = 250  # as if the transitions had arrived from actors
        while learner.updates < 2 * LOG_EVERY_UPDATES + 5:
            assert node.poll()
        # One read per logging round, none per update.
        assert learner.metric_reads == 2
        losses = [entry for entry in recorder.logged if not entry[0].startswith("run/")]
        steps = sorted({step for _, _, step in losses})
        assert steps == [LOG_EVERY_UPDATES, 2 * LOG_EVERY_UPDATES]
        names = {name for name, _, _ in losses}
        assert {"loss_actor", "loss_qvalue", "q1_mean", "updates"} <= names
        assert all(math.isfinite(v) for _, v, _ in losses)
        latest = node.last_metrics  # read on demand: the latest update's, not the last logged
        assert latest["updates"] == learner.updates
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def _node_with_data(tmp_path, overrides=()):
    cfg = load_config([], [*TINY, *overrides]).checked()
    torch.manual_seed(0)
    learner = Learner(cfg.model, cfg.sac, cfg.observation.variant)
    bus = LocalBus()
    node = make_learner_node(cfg, bus, tmp_path, learner=learner, scalar_logger=ScalarRecorder())
    node.replay.extend(synthetic_transitions(250, cfg.observation.variant))
    node.env_steps = 250
    return node, bus


def _poison(learner):
    alpha = learner.critic.encoders[0].encoding.alpha
    learner.critic_optim.state[alpha]["exp_avg_sq"].fill_(float("inf"))


def test_nonfinite_optimiser_state_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    from dclpp_dist.learning.checkpoint import list_checkpoints

    node, bus = _node_with_data(tmp_path)
    try:
        while node.learner.updates < 5:
            node.poll()
        good = node.checkpoint()  # catches up to the UTD buffer first
        poisoned_at = node.learner.updates
        _poison(node.learner)
        for _ in range(2 * LOG_EVERY_UPDATES):
            node.poll()
            if node.finished:
                break
        assert node.finished and node.failed is not None
        assert "non-finite critic optimiser state exp_avg_sq" in node.failed
        assert str(good) in node.failed
        assert node.learner.updates <= poisoned_at + LOG_EVERY_UPDATES  # at the next window
    finally:
        assert node.close(final_checkpoint=True) is None  # no checkpoint of the broken state
        bus.close()
    assert list_checkpoints(tmp_path) == [good]
    assert (tmp_path / "checkpoints" / "step_000000000.health.json").is_file()


def _last(sub):
    item = None
    while (nxt := sub.try_recv()) is not None:
        item = nxt
    return item[1]


@pytest.mark.parametrize("how", ["target reached", "non-finite stop"])
def test_actors_are_told_the_run_finished_only_when_it_reached_its_target(tmp_path, how):
    """A non-finite stop ends the learner's loop (`finished`) but not the run: actors told
    `run_finished` exit 0, which compose's `restart: on-failure` never restarts, so the learner
    it restarts found no actor (seen: `actors 0`, 0 env steps, for good)."""
    from dclpp_dist.runtime.status import decode_status
    from dclpp_dist.transport.messages import decode_control

    node, bus = _node_with_data(tmp_path)
    control = bus.subscribe(node.keys.control(), capacity=1, newest_only=True)
    status = bus.subscribe(node.keys.status("learner", 0), capacity=1, newest_only=True)
    try:
        if how == "target reached":
            node.finished = True
        else:
            node.poll()
            _poison(node.learner)
            for _ in range(2 * LOG_EVERY_UPDATES):
                node.poll()
                if node.finished:
                    break
            assert node.finished and node.failed is not None
        node.close(final_checkpoint=True)
        expected = how == "target reached"
        assert node.run_finished is expected
        assert decode_control(_last(control)).run_finished is expected
        assert decode_status(_last(status))["run_finished"] is expected
    finally:
        bus.close()


def test_another_learner_publishing_in_the_run_is_warned_about_once(tmp_path, caplog):
    """Two stacks with one run id on one router: each learner hears the other's status."""
    from dclpp_dist.runtime.status import StatusPublisherState, encode_status

    node, bus = _node_with_data(tmp_path)
    other = StatusPublisherState(run_id=node.keys.run_id, role="learner", id=0, pid=4242)
    try:
        node.publish_status()  # its own status: no warning
        for _ in range(3):
            fields = dict(node.status_fields(), policy_epoch=node.epoch - 5)
            bus.put(node.keys.status("learner", 0), encode_status(other.message(**fields)))
            with caplog.at_level("WARNING", logger="dclpp.learner"):
                node.read_ledger()
        warned = [r.getMessage() for r in caplog.records if "another learner" in r.getMessage()]
        assert len(warned) == 1, warned
        assert "pid 4242" in warned[0] and "DCLPP_RUN_ID" in warned[0]
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_stop_on_nonfinite_false_lets_the_run_go_on(tmp_path):
    node, bus = _node_with_data(tmp_path, ["run.stop_on_nonfinite=false"])
    try:
        node.poll()
        _poison(node.learner)
        for _ in range(LOG_EVERY_UPDATES + 10):
            node.poll()
        assert not node.finished and node.failed is None
        assert node.learner.updates > LOG_EVERY_UPDATES
        assert node.nonfinite_seen is not None
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_status_figures_go_to_the_scalar_logger(tmp_path):
    cfg = load_config([], TINY).checked()
    bus = LocalBus()
    recorder = ScalarRecorder()
    node = make_learner_node(cfg, bus, tmp_path, scalar_logger=recorder)
    try:
        node.env_steps = 120
        node.publish_status()
        node.publish_status()  # within RUN_SCALARS_EVERY_S: not logged again
        names = [name for name, _, _ in recorder.logged]
        assert names.count("run/transitions_per_s") == 1
        assert {
            "run/success_rate_recent",
            "run/utd_ratio",
            "run/policy_lag_mean",
            "run/transitions_lost",
            "run/messages_rejected",
            "run/actors_alive",
        } <= set(names)
        assert {step for _, _, step in recorder.logged} == {120}
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_membership_is_kept_from_liveliness_events(tmp_path):
    cfg = load_config([], TINY).checked()
    bus = LocalBus()
    node = make_learner_node(cfg, bus, tmp_path)
    reads = []
    real_alive = node._alive.alive
    node._alive.alive = lambda: reads.append(1) or real_alive()
    try:
        token = bus.declare_alive(node.keys.alive("actor", 4))
        assert node.update_membership() == {4}
        for _ in range(50):
            node.poll()
        assert len(reads) == 1  # nothing changed: no re-read on any poll
        token.close()
        assert node.update_membership() == set() and len(reads) == 2
        bus.declare_alive(node.keys.alive("actor", 4))
        assert node.update_membership() == {4} and node.actor_restarts == 1
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_a_drawn_id_actor_replaced_by_a_new_drawn_id_counts_as_a_restart(tmp_path):
    """Compose restarts a drawn-id actor's container: the new process draws a new id."""
    from dclpp_dist.runtime.identity import AUTO_ID_LOW

    node, bus = _node_for_fake_actors(tmp_path)
    first, second, third = AUTO_ID_LOW + 11, AUTO_ID_LOW + 12, AUTO_ID_LOW + 13
    try:
        token = bus.declare_alive(node.keys.alive("actor", first))
        explicit = bus.declare_alive(node.keys.alive("actor", 3))
        assert node.update_membership() == {first, 3} and node.actor_restarts == 0
        token.close()
        explicit.close()
        assert node.update_membership() == set()
        bus.declare_alive(node.keys.alive("actor", second))
        assert node.update_membership() == {second} and node.actor_restarts == 1
        bus.declare_alive(node.keys.alive("actor", third))
        assert node.update_membership() == {second, third}
        assert node.actor_restarts == 1, "one drawn id left, one replaced it: a new one is new"
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def _node_for_fake_actors(tmp_path, ingest_thread=False):
    """A node of run `utd` on a LocalBus, for `FakeActors` (chunks of 10 transitions)."""
    cfg = load_config([], [*TINY, "run.run_id=utd", "transport.chunk_transitions=10"]).checked()
    bus = LocalBus(block_timeout_s=10)
    node = make_learner_node(cfg, bus, tmp_path, ingest_thread=ingest_thread)
    return node, bus


def test_ingest_thread_decodes_off_the_training_thread(tmp_path):
    import threading
    import time

    from tests.unit.runtime.test_utd_protocol import FakeActors

    node, bus = _node_for_fake_actors(tmp_path, ingest_thread=True)
    threads = set()
    real_decode = node._ingest._decode
    node._ingest._decode = lambda *a: threads.add(threading.get_ident()) or real_decode(*a)
    actors = FakeActors(bus, [0])
    try:
        actors.send(3)
        bus.put(node.keys.transitions(0), b"not a frame")
        deadline = time.monotonic() + 30
        while (node.env_steps < 30 or node.messages_rejected < 1) and time.monotonic() < deadline:
            node.poll()
        assert node.env_steps == 30 and node.messages_rejected == 1
        assert threads and threading.get_ident() not in threads
    finally:
        actors.close()
        node.close(final_checkpoint=False)
        bus.close()


def test_a_non_finite_value_met_during_the_checkpoint_catch_up_saves_nothing(tmp_path):
    from dclpp_dist.learning.checkpoint import list_checkpoints

    node, bus = _node_with_data(tmp_path)  # 250 env steps, 0 updates: the catch-up must train
    try:
        node.poll()
        _poison(node.learner)
        assert node.checkpoint() is None
        assert node.failed is not None and node.finished
        assert list_checkpoints(tmp_path) == []
    finally:
        assert node.close(final_checkpoint=True) is None
        bus.close()


def test_a_frame_that_fails_to_decode_is_counted_while_inserts_are_held(tmp_path):
    node, bus = _node_with_data(tmp_path, ["replay.utd_error_buffer_updates=40"])
    try:
        assert node.inserts_held()  # 250 env steps, no update yet
        for _ in range(3):
            bus.put(node.keys.transitions(0), b"not a frame")
        assert node.drain() == 0
        assert node.messages_rejected == 3 and node.env_steps == 250
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_the_final_checkpoint_catches_up_after_the_run_finished(tmp_path):
    from dclpp_dist.learning.checkpoint import load_checkpoint

    # As at the end of `train`: the target was reached within the buffer, then the last drain
    # inserted what the actors had in flight (here 250 steps with no update yet).
    node, bus = _node_with_data(tmp_path, ["replay.utd_error_buffer_updates=40"])
    try:
        node.finished = True
        assert node.inserts_held()
        path = node.close(final_checkpoint=True)
    finally:
        bus.close()
    data = load_checkpoint(path)
    gap = data["learner"]["updates"] - data["counters"]["env_steps"]
    assert -40 <= gap <= 0, gap


def test_one_drain_inserts_its_chunks_in_one_replay_extend(tmp_path):
    from tests.unit.runtime.test_utd_protocol import FakeActors

    node, bus = _node_for_fake_actors(tmp_path)
    extends = []
    real_extend = node.replay.extend
    node.replay.extend = lambda td: extends.append(td.shape[0]) or real_extend(td)
    accepted = []
    real_accept = node._accept
    node._accept = lambda item: accepted.append(item.td) or real_accept(item)
    actors = FakeActors(bus, [0, 1])
    try:
        actors.send(3)  # 6 chunks of 10 waiting
        assert node.drain() == 60
        assert extends == [60] and len(node.replay) == 60 and node.env_steps == 60
        stored = node.replay.storage[:60]
        for key in ("points", ("next", "reward"), ("next", "state")):
            assert torch.equal(stored[key], torch.cat([td[key] for td in accepted])), key
        assert node.drain() == 0 and extends == [60]
    finally:
        actors.close()
        node.close(final_checkpoint=False)
        bus.close()


def test_what_a_departed_actor_sent_and_never_arrived_counts_as_lost(tmp_path):
    from dclpp_dist.runtime.status import StatusPublisherState, decode_status, encode_status
    from tests.unit.runtime.test_utd_protocol import FakeActors

    node, bus = _node_for_fake_actors(tmp_path)
    node.ledger.grace_s = 0.0
    actors = FakeActors(bus, [0, 1])
    statuses = bus.subscribe(node.keys.status("learner", 0), capacity=8, newest_only=True)

    def actor_status(actor_id, sent):
        fields = dict(
            env_steps=sent,
            env_steps_per_s=0.0,
            episodes=0,
            policy_version=0,
            transitions_sent=sent,
            mode="pid",
            incarnation=actors.streams[actor_id][0],
        )
        bus.put(
            node.keys.status("actor", actor_id),
            encode_status(StatusPublisherState("utd", "actor", actor_id).message(**fields)),
        )

    try:
        actors.send(2)  # 2 chunks of 10 each
        node.drain()
        assert node.update_membership() == {0, 1}
        actor_status(0, 40)  # actor 0 says it sent 4 chunks: the last 2 never came
        actor_status(1, 20)
        node.read_ledger()
        assert node.transitions_lost == 0  # both still members: chunks may be in flight
        actors.leave(0)
        actors.leave(1)
        node.update_membership()
        assert node.read_ledger() == 20 and node.transitions_lost == 20
        node.publish_status()
        learner = decode_status(statuses.try_recv()[1])
        assert learner["transitions_lost"] == 20
        assert node.counters()["transitions_lost"] == 20
    finally:
        actors.close()
        node.close(final_checkpoint=False)
        bus.close()


def test_actors_leaving_at_the_runs_end_are_info_and_mid_run_a_warning(tmp_path, caplog):
    import logging

    from tests.unit.runtime.test_utd_protocol import FakeActors

    node, bus = _node_for_fake_actors(tmp_path)
    actors = FakeActors(bus, [0, 1])
    try:
        actors.send(1)
        node.drain()
        assert node.update_membership() == {0, 1}
        with caplog.at_level(logging.INFO, logger="dclpp"):
            actors.leave(0)  # mid-run: a crash or a partition, worth a warning
            node.update_membership()
            node.ending = True  # the shell stops (signal or target reached)
            actors.leave(1)
            node.update_membership()
        left = [(r.levelno, r.getMessage()) for r in caplog.records if "left the run" in r.msg]
        assert left == [
            (logging.WARNING, "actor 0 left the run"),
            (logging.INFO, "actor 1 left the run (the run is ending)"),
        ]
    finally:
        actors.close()
        node.close(final_checkpoint=False)
        bus.close()


def _finished_node_with_actor(tmp_path, linger_overrides=()):
    """A finished run's node that knew actor 4 (an unauthenticated run: its token suffices)."""
    node, bus = _node_with_data(tmp_path, linger_overrides)
    token = bus.declare_alive(node.keys.alive("actor", 4))
    assert node.update_membership() == {4}
    node.finished = True
    return node, bus, token


def _actor_status(node, **fields):
    from dclpp_dist.runtime.status import StatusPublisherState, encode_status

    state = StatusPublisherState(run_id=node.keys.run_id, role="actor", id=4)
    base = dict(
        env_steps=0,
        env_steps_per_s=0.0,
        episodes=0,
        policy_version=0,
        transitions_sent=0,
        mode="policy",
        incarnation=7,
    )
    return encode_status(state.message(**{**base, **fields}))


def test_a_finished_learner_repeats_its_end_until_every_known_actor_said_it_heard_it(tmp_path):
    import threading
    import time

    from dclpp_dist.transport.messages import decode_control

    node, bus, token = _finished_node_with_actor(tmp_path)
    controls = bus.subscribe(node.keys.control(), capacity=64)
    try:
        node.finish(final_checkpoint=False)
        assert node.awaiting_finish() == {4}
        said = threading.Timer(
            1.2,
            lambda: bus.put(node.keys.status("actor", 4), _actor_status(node, run_finished=True)),
        )
        said.start()
        started = time.monotonic()
        node.linger(30.0)
        took_s = time.monotonic() - started
        said.join()
        assert 1.0 < took_s < 10.0, "it waits for the actor's word, then leaves at once"
        assert node.awaiting_finish() == set()
        repeated = []
        while (item := controls.try_recv()) is not None:
            repeated.append(decode_control(item[1]))
        assert len(repeated) >= 3 and all(c.run_finished for c in repeated)
        counters = [c.counter for c in repeated]
        assert counters == sorted(set(counters)), "each repeat is a fresh (epoch, counter)"
    finally:
        token.close()
        node.withdraw()
        bus.close()


def test_the_linger_is_bounded_and_names_the_actors_that_never_answered(tmp_path, caplog):
    import time

    node, bus, token = _finished_node_with_actor(tmp_path)
    token.close()  # actor 4 is cut off: its token went, and it never says anything
    try:
        node.finish(final_checkpoint=False)
        started = time.monotonic()
        with caplog.at_level("INFO", logger="dclpp.learner"):
            node.linger(0.6)
        assert 0.5 < time.monotonic() - started < 5.0
        said = " ".join(r.getMessage() for r in caplog.records)
        assert "staying up to 1 s until actor(s) 4" in said
        assert "actor(s) 4 never said they heard the run finished" in said
    finally:
        node.withdraw()
        bus.close()


def test_a_learner_that_did_not_finish_the_run_does_not_linger_and_answers_no_finish(tmp_path):
    import time

    from dclpp_dist.transport.messages import decode_control

    node, bus, token = _finished_node_with_actor(tmp_path)
    node.finished = False
    try:
        assert bus.query(node.keys.run_finished(), 1.0) is None, "still training: no answer"
        started = time.monotonic()
        node.linger(30.0)
        assert time.monotonic() - started < 0.5
        node.finished = True
        first = decode_control(bus.query(node.keys.run_finished(), 1.0))
        second = decode_control(bus.query(node.keys.run_finished(), 1.0))
        assert first.run_finished and first.epoch == node.epoch
        assert second.counter > first.counter, "a fresh counter per answer: never 'replayed'"
    finally:
        token.close()
        node.close(final_checkpoint=False)
        bus.close()


def test_the_chunk_queue_is_bounded_by_transport_transitions_queue_bytes(tmp_path):
    node, bus = _node_with_data(tmp_path, ["transport.transitions_queue_bytes=1048576"])
    try:
        assert node._chunks._queue.max_bytes == 2**20
    finally:
        node.close(final_checkpoint=False)
        bus.close()
