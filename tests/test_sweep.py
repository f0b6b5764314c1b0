"""smcd.sweep: specs are checked before anything runs, local runs are deterministic and
resume, and the same sweep on a local Ray instance gives the local rows row for row."""

import json
import pickle

import pytest
import smcd
from smcd import sweep

# A filter sweep over 4 cells with two training dropout rates (two models, each used by
# two cells), with tiny models and tasks.
TINY_FILTER = {
    "particles": [10, 300],
    "dropout": [0.3, 0.5],
    "latent": 16,
    "tasks": 4,
    "episodes": 4,
    "epochs": 1,
    "heldout_tasks": 3,
    "burn_in": 5,
    "lookahead": 3,
}
TINY_CONTROL = {
    "dt_s": [0.05, 0.1],
    "latent": 8,
    "tasks": 2,
    "episodes": 2,
    "epochs": 1,
    "repetitions": 2,
    "steps": 12,
    "particles": 20,
    "pf_particles": 20,
}


def results(rows):
    """The rows less their wall times (the only field that may differ between runs)."""
    out = []
    for r in rows:
        r = dict(r)
        assert r.pop("wall_s") >= 0.0
        out.append(r)
    return out


@pytest.mark.parametrize(
    ("protocol", "axes", "message"),
    [
        (
            "filter",
            {"sigma": [0.1]},
            'invalid argument parameter: the filter protocol has no parameter "sigma" (it has '
            "particles, flip_prob, sigma_obs, heldout_tasks, burn_in, lookahead, training, "
            "latent, depth, dropout, lr, batch_size, epochs, tasks, episodes, episode_steps, "
            "outer_lr, inner_epochs)",
        ),
        ("train", {"latent": []}, "invalid argument latent: needs at least one value"),
        (
            "filter",
            {"flip_prob": [0.01, 1.5]},
            "invalid argument flip_prob: must be a number in [0, 1], got 1.5",
        ),
        ("filter", {"particles": [50, 200, 50]}, "invalid argument particles: lists 50 twice"),
        (
            "train",
            {"latent": [64, "big"]},
            'invalid argument latent: expected an integer, got "big"',
        ),
        (
            "control",
            {"feedback": [1]},
            'invalid argument feedback: expected one of "measured", "predicted", got 1',
        ),
    ],
)
def test_bad_specs_raise_the_exact_value_error(protocol, axes, message, tmp_path):
    for make in (
        lambda: sweep.SweepSpec(protocol, axes),
        lambda: sweep.run({"protocol": protocol, "axes": axes}, out=tmp_path / "s"),
        # Checked in the driver, before Ray is imported or started.
        lambda: sweep.run({"protocol": protocol, "axes": axes}, backend="ray", out=tmp_path / "s"),
    ):
        with pytest.raises(smcd.InvalidParameterError) as e:
            make()
        assert isinstance(e.value, ValueError) and isinstance(e.value, smcd.SmcdError)
        assert str(e.value) == message
    assert not (tmp_path / "s").exists(), "nothing ran"


def test_bad_protocol_backend_and_sample():
    with pytest.raises(
        smcd.InvalidParameterError,
        match='expected one of "train", "filter", "control", got "drone"',
    ):
        sweep.SweepSpec("drone")
    with pytest.raises(
        smcd.InvalidParameterError, match="backend must be 'local' or 'ray', got 'spark'"
    ):
        sweep.run(sweep.SweepSpec("train", {}), backend="spark")  # type: ignore[arg-type]
    with pytest.raises(smcd.InvalidParameterError, match=r"asks for 5 cells; the grid has 2"):
        sweep.SweepSpec("train", {"latent": [8, 16]}, sample=5)
    with pytest.raises(TypeError):
        sweep.run(["train"])  # type: ignore[arg-type]


def test_specs_round_trip_and_describe_themselves():
    spec = sweep.SweepSpec("filter", TINY_FILTER, seed=3)
    assert spec.n_cells == 4 and spec.protocol == "filter" and spec.seed == 3
    assert list(spec.axes)[:2] == ["particles", "heldout_tasks"], "protocol order"
    assert sweep.SweepSpec.from_dict(spec.to_dict()) == spec
    assert sweep.SweepSpec.from_json(spec.to_json()) == spec
    assert pickle.loads(pickle.dumps(spec)) == spec
    cells = spec.cells()
    assert [(c["particles"], c["dropout"]) for c in cells] == [
        (10, 0.3),
        (10, 0.5),
        (300, 0.3),
        (300, 0.5),
    ]
    assert all(c["flip_prob"] == 0.01 for c in cells), "defaults fill the rest"
    assert sweep.SweepSpec("control").n_cells == 18, "the embedded default sweep"
    assert sweep.protocols() == ("train", "filter", "control")
    names = [p["name"] for p in sweep.parameters("control")]
    assert names[:3] == ["dt_s", "target_speed_rad_s", "feedback"]
    assert sweep.metrics("train")[0]["name"] == "heldout_mse"


def test_local_rows_match_across_threads_and_resume(tmp_path):
    spec = sweep.SweepSpec("filter", TINY_FILTER, seed=5)
    one = results(sweep.run(spec, threads=1))
    assert len(one) == 4 and all("error" not in r and r["metrics"]["mse"] > 0 for r in one)
    assert len({r["metrics"]["mse"] for r in one}) > 1
    for threads in (2, 8):
        assert results(sweep.run(spec, threads=threads)) == one
    # A dict spec is the same sweep.
    assert results(sweep.run(spec.to_dict())) == one
    # Stopped after one row, half-way through the second: resumed to the same rows.
    out = tmp_path / "s"
    sweep.run(spec, out=out)
    lines = (out / "sweep.jsonl").read_text().splitlines()
    (out / "sweep.jsonl").write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    assert results(sweep.run(spec, out=out, threads=2)) == one
    assert len((out / "sweep.jsonl").read_text().splitlines()) == 4


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.parametrize(("protocol", "axes"), [("filter", TINY_FILTER), ("control", TINY_CONTROL)])
def test_ray_gives_the_local_rows_row_for_row(ray_instance, protocol, axes, tmp_path):
    spec = sweep.SweepSpec(protocol, axes, seed=7)
    local = results(sweep.run(spec, threads=2))
    on_ray = results(sweep.run(spec, backend="ray"))
    assert on_ray == local
    # With a folder: rows and models kept; a second Ray run (or a local one) finds them.
    out = tmp_path / "ray"
    assert results(sweep.run(spec, backend="ray", out=out)) == local
    assert len((out / "sweep.jsonl").read_text().splitlines()) == spec.n_cells
    assert len(list((out / "models").glob("*.safetensors"))) == 2, "two models, each trained once"
    assert results(sweep.run(spec, backend="ray", out=out)) == local
    assert results(sweep.run(spec, out=out)) == local
    assert len((out / "sweep.jsonl").read_text().splitlines()) == spec.n_cells


def test_ray_resumes_a_stopped_sweep_and_ignores_its_thread_count(ray_instance, tmp_path):
    spec = sweep.SweepSpec("filter", TINY_FILTER, seed=11)
    local = results(sweep.run(spec, threads=1))
    # A local run stopped after one row, half-way through writing the second, and one of
    # its two models never saved: Ray finishes it with the rows of an uninterrupted run.
    out = tmp_path / "s"
    sweep.run(spec, out=out)
    lines = (out / "sweep.jsonl").read_text().splitlines()
    (out / "sweep.jsonl").write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    models = sorted((out / "models").glob("*.safetensors"))
    assert len(models) == 2
    models[0].unlink()
    assert results(sweep.run(spec, backend="ray", out=out, threads=2)) == local
    rows = [json.loads(line) for line in (out / "sweep.jsonl").read_text().splitlines()]
    assert len(rows) == spec.n_cells
    assert sorted(map(json.dumps, results(rows))) == sorted(map(json.dumps, local)), (
        "each cell once"
    )
    assert len(list((out / "models").glob("*.safetensors"))) == 2, "the missing model saved again"
    # Two threads a task and one give the same rows.
    assert results(sweep.run(spec, backend="ray", threads=2)) == local


def test_module_docstring_example_runs():
    import doctest

    failures, tried = doctest.testmod(sweep, verbose=False)
    assert tried > 0 and failures == 0
