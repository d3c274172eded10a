"""advjax.run.warp_kernels: the physics' CUDA kernels built ahead of time on a machine without a GPU. The launches
of a Warp step on the CPU are recorded with the block size a CUDA launch would use, and a module compiled for
sm_90 lands under the cache name a GPU launch at that block size looks for. Skipped without warp-lang."""

import os
import subprocess
import sys

import pytest

from tests.helpers import ROOT

pytestmark = pytest.mark.skipif(__import__("importlib").util.find_spec("warp") is None, reason="needs warp-lang")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "advjax.run.warp_kernels", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_cli_refuses_an_old_arch_and_a_task_without_physics():
    proc = _cli("--arch", "60")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "75 and above" in proc.stderr
    proc = _cli("--task", "PointReach")
    assert proc.returncode == 2 and "not an MJX task" in proc.stderr and "DClawTurnFixed" in proc.stderr


@pytest.mark.slow
def test_recorded_launches_compile_under_the_names_a_gpu_launch_looks_for(tmp_path):
    import warp
    from advjax.run import warp_kernels

    with warp_kernels.recording_launches() as seen:
        warp_kernels.step_once("DClawTurnFixed", "fast")
    assert warp.launch.__name__ == "launch" and warp.launch.__module__.startswith("warp")  # unpatched after
    dims = set().union(*seen.values())
    # a CPU launch runs at block size 1; the record keeps what CUDA would use: 256 by default, tile sizes below it
    assert 256 in dims and any(d < 256 for d in dims) and 1 not in dims
    assert len(seen) >= 20  # the step launches the collision, smooth dynamics and solver kernels
    module, block_dim = next((m, min(d)) for m, d in seen.items() if min(d) < 256)
    path = warp_kernels.compile_module(module, block_dim, 90)
    name = module.get_module_identifier(block_dim)
    assert os.path.basename(path) == f"{name}.sm90.cubin"
    assert os.path.basename(os.path.dirname(path)) == name  # the cache's folder per module
    assert name != module.get_module_identifier(256)  # the block size is part of the name
    with open(path, "rb") as f:
        assert f.read(4) == b"\x7fELF"  # a CUBIN is an ELF image
