"""mmjax as a user installs it: built as a wheel, installed outside the checkout, run from another folder.

The wheel must carry everything a run needs (the ready configs are package data: `mmjax.config.ready`),
and nothing may depend on the working directory being a checkout.
"""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(args, **kw):
    out = subprocess.run(args, capture_output=True, text=True, timeout=300, **kw)
    assert out.returncode == 0, (out.stdout[-2000:], out.stderr[-3000:])
    return out.stdout


def test_the_wheel_runs_a_ready_config_outside_the_checkout(tmp_path):
    source = tmp_path / "source"  # a copy of what the wheel is built from: the checkout stays untouched
    shutil.copytree(ROOT / "src", source / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    # the test extra's setuptools builds it (no build environment fetched)
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path / "dist"),
            str(source),
        ]
    )
    (wheel,) = (tmp_path / "dist").glob("mmjax-*.whl")
    ready = sorted(p.name for p in (ROOT / "sweeps").glob("*.toml"))
    with zipfile.ZipFile(wheel) as z:
        assert sorted(Path(n).name for n in z.namelist() if n.startswith("mmjax/sweeps/")) == ready
    site = tmp_path / "site"
    _run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)])
    work = tmp_path / "work"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site))  # the installed wheel, ahead of the checkout's editable install
    where = _run(
        [
            sys.executable,
            "-c",
            "import mmjax, mmjax.notebook as nb; print(mmjax.__file__); print(nb.setup('t', {'default': {}}).root)",
        ],
        cwd=work,
        env=env,
    ).splitlines()
    assert where[0].startswith(str(site)) and (Path(where[-1]) / "sweeps" / ready[0]).is_file()
    _run(
        [
            sys.executable,
            "-m",
            "mmjax.cli",
            "-q",
            "mc",
            "mc_paper_mass20_payload_multisine",
            "--samples",
            "8",
            "--set",
            "simulation.horizon=0.1",
            "--set",
            "simulation.transient=0.05",
            "--set",
            "mc.chunk_size=8",
            "--set",
            'mc.observers=["ndo"]',
            "--out",
            "run",
        ],
        cwd=work,
        env=env,
    )
    assert (work / "run" / "mc.h5").is_file() and (work / "run" / "report.html").is_file()
    out = subprocess.run(
        [sys.executable, "-m", "mmjax.cli", "mc", "no_such_config"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (
        out.returncode != 0
        and "no such config file; the ready configs are compare_paper_laws, " in out.stderr
        and "mc_paper_mass20_payload_multisine, " in out.stderr  # the installed wheel's ready configs, by name
    )
    assert len(out.stderr.strip().splitlines()) == 1
