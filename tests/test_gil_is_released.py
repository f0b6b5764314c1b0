"""The GIL is released inside long calls: another Python thread keeps running meanwhile.

No wall-time thresholds: the other thread counts, and the count must have advanced while
the main thread was inside the call (with the GIL held it could not advance at all).
"""

import sys
import threading
import time

import numpy as np
import pytest
import smcd
from _reference import random_net


@pytest.fixture(scope="module")
def workload():
    rng = np.random.default_rng(0)
    model = random_net(rng, [2, 256, 256, 2], mask_layers=[0, 1]).smcd()
    xs = rng.standard_normal((150, 2)).astype(np.float32)
    zs = rng.standard_normal((150, 2)).astype(np.float32)
    return model, xs, zs


class Counter:
    """A thread that counts, handing the GIL back after every increment (sleep(0)).

    The switch interval is raised for the measurement so that the interpreter never forces
    a thread switch: the count can advance only while the main thread has released the GIL
    of its own accord, i.e. inside the call being measured (or in blocking waits outside
    the measured window).
    """

    def __init__(self):
        self.count = 0
        self.started = threading.Event()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self.stop.is_set():
            self.count += 1
            self.started.set()
            time.sleep(0)

    def __enter__(self):
        self.interval = sys.getswitchinterval()
        sys.setswitchinterval(100.0)
        self.thread.start()
        self.started.wait()  # blocks, so the counter thread gets the GIL
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()
        sys.setswitchinterval(self.interval)


def advanced_during(call):
    with Counter() as counter:
        before = counter.count
        call()
        after = counter.count
    return after - before


def test_run_releases_the_gil(workload):
    model, xs, zs = workload
    f = smcd.SmcdFilter(model, n_particles=2000, sigma_obs=0.5)
    assert advanced_during(lambda: f.run(xs, zs)) > 0
    assert f.steps == len(xs)


def test_forward_and_jacobian_release_the_gil(workload):
    model, _, _ = workload
    x = np.random.default_rng(1).standard_normal((20000, 2)).astype(np.float32)
    mask = np.random.default_rng(2).random((20000, model.mask_dim)).astype(np.float32)
    assert advanced_during(lambda: model.forward(x, mask=mask)) > 0
    assert advanced_during(lambda: model.jacobian(x[:4000])) > 0


def test_second_thread_on_same_filter_is_refused_not_corrupting(workload):
    """While one thread runs a filter, another thread's call on it raises instead of racing."""
    model, xs, zs = workload
    f = smcd.SmcdFilter(model, n_particles=2000, sigma_obs=0.5)
    errors = []
    inside = threading.Event()
    done = threading.Event()

    def other():
        inside.wait()
        while not done.is_set():
            try:
                _ = f.ess  # a getter: never releases the GIL, so it cannot block run() itself
            except RuntimeError as e:  # PyO3: the filter is borrowed by the running thread
                errors.append(e)
                return

    t = threading.Thread(target=other)
    t.start()
    try:
        inside.set()
        f.run(xs, zs)
    finally:
        done.set()
        t.join()
    assert errors, "the other thread never ran during run(), or its call was not refused"
    assert "borrow" in str(errors[0]).lower()


def test_train_multitask_releases_the_gil():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((2000, 2)).astype(np.float32)
    y = np.sin(x).astype(np.float32)
    model = smcd.init_mlp([2, 128, 128, 2], seed=0)
    calls = []
    assert (
        advanced_during(
            lambda: smcd.train_multitask(model, x, y, epochs=8, progress=lambda *a: calls.append(a))
        )
        > 0
    )
    assert len(calls) == 8


def test_a_sweep_releases_the_gil():
    from smcd import sweep

    spec = sweep.SweepSpec("train", {"latent": [64, 128], "tasks": 20, "episodes": 20, "epochs": 3})
    rows = []
    assert advanced_during(lambda: rows.extend(sweep.run(spec, threads=1))) > 0
    assert len(rows) == 2
