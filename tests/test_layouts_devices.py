"""The layout property of tests/test_layouts.py on 2 and 3 devices (a process each: the device count is set
before JAX starts), and the ready configs' layout there bitwise equal to its one-device file, draws included."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from test_layouts import READY_LAYOUT

import mmjax


@pytest.fixture(scope="module")
def ready_layout_file(tmp_path_factory):
    return mmjax.monte_carlo(READY_LAYOUT, out=tmp_path_factory.mktemp("ready"), progress=False, report=False).path


# 2 devices: the lowered layouts with chunks in 1, 2 and 4 pieces; 3 devices: the ready layout (2 pieces of
# 128 rows, two variants, a padded chunk) at the real thresholds, bitwise equal to its one-device file
DEVICE_CASES = {2: [(1, "one", False, "long"), (2, "two", True, "long"), (4, "two", True, "long")], 3: []}


@pytest.mark.parametrize("devices", [2, 3])
def test_every_layout_on_several_devices(ready_layout_file, tmp_path, devices):
    cases = DEVICE_CASES[devices]
    script = tmp_path / "devices.py"
    script.write_text(
        textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import jax, mmjax
        mmjax.configure()  # check_file calls the sampler and the rollout directly: float64
        from mmjax.engine import chunks
        import test_layouts as t
        assert jax.local_device_count() == {devices}
        if {devices} == 3:
            ready = mmjax.monte_carlo(t.READY_LAYOUT, out={str(tmp_path / "ready")!r}, progress=False, report=False)
            assert chunks.layout_for(300, 256, 1000).pieces == 2
            t.equal_files(ready.path, {str(ready_layout_file)!r})
            t.check_file(ready.path, rows=1)
        chunks.PIECE_ROWS, chunks.PIECE_MIN_STEPS = t.PIECE_ROWS, t.PIECE_MIN_STEPS
        for i, case in enumerate({cases!r}):
            cfg = t.layout_config(*case, devices={devices})
            t.check_file(mmjax.monte_carlo(cfg, out={str(tmp_path)!r} + f"/case{{i}}", progress=False,
                                           report=False).path)
    """)
    )
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
