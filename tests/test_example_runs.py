"""The PyTorch example runs end to end (on a tiny configuration)."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "python" / "two_link_torch.py"


def test_two_link_torch_example_runs():
    pytest.importorskip("torch")
    small = [
        "--tasks",
        "20",
        "--per-task",
        "20",
        "--epochs",
        "1",
        "--particles",
        "50",
        "--episodes",
        "2",
        "--arm",
        "1.4,1.4",
    ]
    result = subprocess.run(
        [sys.executable, str(EXAMPLE), *small],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "look-ahead MSE before -> after" in result.stdout
    assert "(1.4, 1.4)" in result.stdout
