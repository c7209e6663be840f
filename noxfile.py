"""The floating-point matrix, by hand: ``pip install nox && nox -s kernels oldest``.

Certificates must not hang on the last bits of a BLAS sum or a solver release. These sessions
rerun the design and certificate tests, and the quick suite, under each OpenBLAS kernel this
machine can run (``OPENBLAS_CORETYPE``; threadpoolctl prints which one loaded) and with the
oldest solver releases ``pyproject.toml`` admits. They are not part of CI (``.ci/run``): the
kernel is a property of the machine, and a test that forces one tests nothing there.
"""

from __future__ import annotations

import nox

KERNELS = ("Haswell", "SkylakeX", "Sandybridge", "Nehalem", "Prescott")
DESIGN_TESTS = (
    "tests/test_sampled.py",
    "tests/test_exact.py",
    "tests/test_float_positivity.py",
    "tests/test_design_units.py",
    "tests/test_control_synthesis.py",
    "tests/test_control_regulator.py",
    "tests/test_control_paper_findings.py",
)
#: The oldest releases admitted (and tested) for the design stack.
OLDEST = ("numpy==1.26.4", "scipy==1.11.4", "cvxpy==1.4.4", "clarabel==0.6.0")
WHICH_KERNEL = "import threadpoolctl; print(threadpoolctl.threadpool_info()[0]['architecture'])"


@nox.session
@nox.parametrize("kernel", KERNELS)
def kernels(session: nox.Session, kernel: str) -> None:
    """Newest releases from the index, one OpenBLAS kernel."""
    session.install("torch==2.13.0")
    session.install("-e", ".[all]")
    env = {"OPENBLAS_CORETYPE": kernel}
    session.run("python", "-c", WHICH_KERNEL, env=env)
    session.run("python", "-m", "pytest", "-q", *DESIGN_TESTS, env=env)
    session.run(
        "python", "-m", "baselines.compare", "--suite", "--quick",
        "--out", f"runs/nox-{kernel}", env=env,
    )  # fmt: skip


@nox.session
def oldest(session: nox.Session) -> None:
    """The oldest admitted numpy, scipy, cvxpy and Clarabel, default kernel."""
    session.install(*OLDEST, "matplotlib", "pytest", "hypothesis", "pyyaml", "threadpoolctl")
    session.install("--no-deps", "-e", ".")
    session.install("gymnasium", "pettingzoo")
    session.run("python", "-m", "pytest", "-q", *DESIGN_TESTS)
