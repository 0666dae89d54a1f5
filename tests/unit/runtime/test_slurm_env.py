"""Slurm ids from the environment: the run log's and the status topic's `slurm` fields."""

from dclpp_dist.runtime.slurm_env import slurm_ids, slurm_job
from dclpp_dist.runtime.status import StatusPublisherState, format_table, slurm_status_fields

ARRAY_TASK = {
    "SLURM_JOB_ID": "17",
    "SLURM_ARRAY_JOB_ID": "12",
    "SLURM_ARRAY_TASK_ID": "3",
    "SLURMD_NODENAME": "node2",
    "SLURM_RESTART_COUNT": "1",
}


def test_array_task_ids():
    assert slurm_ids(ARRAY_TASK) == {
        "job": "12_3",
        "job_id": 17,
        "array_job_id": 12,
        "array_task_id": 3,
        "node": "node2",
        "restart_count": 1,
    }


def test_first_run_has_restart_count_0_and_outside_slurm_nothing():
    ids = slurm_ids({"SLURM_JOB_ID": "5", "SLURMD_NODENAME": "n1"})
    assert ids == {"job": "5", "job_id": 5, "node": "n1", "restart_count": 0}
    assert slurm_ids({}) == {} and slurm_job({}) == ""


def test_status_carries_and_shows_the_node():
    assert slurm_status_fields(ARRAY_TASK) == {"slurm_node": "node2", "slurm_job": "12_3"}
    assert slurm_status_fields({}) == {}
    state = StatusPublisherState(run_id="r", role="actor", id=0, slurm={"slurm_node": "node2"})
    m = state.message(
        env_steps=1,
        env_steps_per_s=1.0,
        episodes=0,
        policy_version=-1,
        transitions_sent=1,
        mode="pid",
    )
    assert m["slurm_node"] == "node2"
    table = format_table({"a": m}, now=m["time"])
    assert "node" in table.splitlines()[1] and "node2" in table
