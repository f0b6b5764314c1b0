"""The shipped type stub describes the compiled module, and the package docs run."""

import doctest
import subprocess
import sys
from pathlib import Path

import pytest
import smcd
import smcd._smcd


def test_stubtest_passes(tmp_path):
    pytest.importorskip("mypy.stubtest")
    result = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "smcd._smcd"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_package_and_a_typed_user_pass_mypy_strict(tmp_path):
    pytest.importorskip("mypy")
    user = tmp_path / "user.py"
    user.write_text(
        "import numpy as np\n"
        "import numpy.typing as npt\n"
        "import smcd\n"
        "m = smcd.MaskedMlp([np.ones((4, 2)), np.ones((1, 4))], [np.zeros(4), np.zeros(1)], dropout=0.5, mask_layers='last')\n"
        "f = smcd.SmcdFilter(m, n_particles=10, sigma_obs=[0.1])\n"
        "r: smcd.StepReport = f.step([0.0, 1.0], [0.5])\n"
        "y: npt.NDArray[np.float32] = f.predict(np.zeros(2), mode='mixture')\n"
        "ess: float = r.ess + f.ess\n"
        "masks: npt.NDArray[np.bool_] = f.masks\n"
    )
    for target in (["-p", "smcd"], [str(user)]):
        result = subprocess.run(
            [sys.executable, "-m", "mypy", "--strict", *target],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            check=False,
        )
        assert result.returncode == 0, result.stdout + result.stderr


def test_stub_and_marker_ship_with_the_package():
    package = Path(smcd.__file__).parent
    assert (package / "_smcd.pyi").is_file()
    assert (package / "py.typed").is_file()


def test_package_reexports_the_module():
    assert set(smcd.__all__) == set(smcd._smcd.__all__)
    for name in smcd.__all__:
        assert getattr(smcd, name) is getattr(smcd._smcd, name)


def test_package_docstring_example_runs():
    failures, tried = doctest.testmod(smcd, verbose=False)
    assert tried > 0 and failures == 0
