"""The benchmarks still run against the library: their own checks, at their smallest sizes
(the suite does not time anything; `make bench` does, and runs the smoke runs marked
``benchmark`` first)."""

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).parents[1] / "benchmarks"


def test_bench_train_variants_agree_on_one_batch(tiny_dataset, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import bench_train

    samples, model = bench_train.setup(tiny_dataset)
    bench_train.check_agreement(model, samples)  # fused, module by module, PyG, edge loop


@pytest.mark.benchmark  # about 40 s: `make bench`, not the suite
@pytest.mark.parametrize(
    ("script", "args", "expected"),
    [
        ("bench_kinematics.py", ["--quick"], "ours / pytorch_kinematics"),
        (
            "bench_generate.py",
            [
                "--robots",
                "2",
                "--targets-per-robot",
                "50",
                "--skip-scale",
                "--end-to-end",
                "2,4,20",
            ],
            "native / fastest PyBullet",
        ),
        (
            "bench_ik.py",
            ["--targets", "8", "--sample-targets", "4", "--robot", "kuka_iiwa/model"],
            "random best",
        ),
        (
            "bench_design.py",
            [
                "--suites",
                "table",
                "--methods",
                "cma,gradient",
                "--seeds",
                "1",
                "--dof",
                "3",
                "--budgets",
                "16,32",
            ],
            "smallest design reaching 99 %",
        ),
    ],
)
def test_benchmark_runs_at_its_smallest(script, args, expected):
    result = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert expected in result.stdout
