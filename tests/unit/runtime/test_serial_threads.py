"""Serial mode gives its learner the CPUs minus one for the in-process actor (or `sac.threads`),
as the distributed learner gets, instead of torch's one thread per CPU, which oversubscribes a
busy box (0.3 against 6.2 updates/s measured beside two CPU-bound processes on 2 cores)."""

import dataclasses

import pytest
import torch

from dclpp_dist.config import Config
from dclpp_dist.runtime import serial, wiring


@pytest.fixture(autouse=True)
def keep_torch_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize(
    ("cpus", "threads_cfg", "want"), [(4, 0, 3), (2, 0, 1), (1, 0, 1), (4, 2, 2)]
)
def test_serial_learner_threads(monkeypatch, cpus, threads_cfg, want):
    monkeypatch.setattr(wiring, "cpu_count", lambda: cpus)
    cfg = Config()
    cfg = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, threads=threads_cfg))
    assert serial.set_serial_threads(cfg) == want
    assert torch.get_num_threads() == want
