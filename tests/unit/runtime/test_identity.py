"""Actor identity: drawn ids avoid live ones; task streams of processes never coincide."""

import random

from dclpp_dist.runtime.identity import AUTO_ID_HIGH, AUTO_ID_LOW, draw_actor_id, new_task_stream
from dclpp_dist.sim.env import training_task_seed


class Scripted:
    """Returns the scripted values in turn."""

    def __init__(self, values):
        self.values = list(values)

    def randrange(self, start, stop):
        value = self.values.pop(0)
        assert start <= value < stop
        return value


def test_a_drawn_id_is_never_a_live_one():
    taken = {AUTO_ID_LOW + 1, AUTO_ID_LOW + 2}
    assert (
        draw_actor_id(taken, Scripted([AUTO_ID_LOW + 1, AUTO_ID_LOW + 2, AUTO_ID_LOW + 7]))
        == AUTO_ID_LOW + 7
    )


def test_drawn_ids_lie_above_explicit_ranges_and_are_json_exact():
    rng = random.Random(0)
    ids = {draw_actor_id(set(), rng) for _ in range(1000)}
    assert len(ids) == 1000
    assert all(AUTO_ID_LOW <= i < AUTO_ID_HIGH for i in ids)
    assert all(float(i) == i for i in ids)


def test_a_restarted_actor_with_the_same_id_plays_other_tasks():
    first = {training_task_seed(1, 5, e, 11) for e in range(200)}
    restarted = {training_task_seed(1, 5, e, 12) for e in range(200)}
    serial = {training_task_seed(1, 5, e) for e in range(200)}
    assert not first & restarted and not first & serial and not restarted & serial
    assert training_task_seed(1, 5, 3, 0) == training_task_seed(1, 5, 3)  # serial unchanged


def test_task_streams_are_positive_and_distinct():
    streams = {new_task_stream() for _ in range(1000)}
    assert len(streams) == 1000 and min(streams) > 0
