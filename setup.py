"""The compiled part of qpctrl: the extension ``qpctrl._step`` (csrc/step.cpp, the control step in C++,
and csrc/dynamics.cpp, the closed-loop dynamics' kernels, bound with pybind11) and daqp's C solver,
built into it; the kinematics are pinocchio's (its headers
and its library from the pin wheel, Eigen's headers from the cmeel-eigen wheel).

Everything else is in pyproject.toml. daqp's C sources come from daqp's source distribution on the
package registry (the same version as the daqp wheel qpctrl depends on, constraints.txt), fetched by
pip at build time into ``build/``; ``QPCTRL_DAQP_SDIST`` names a local copy (a .tar.gz) instead.
They are compiled with the flags daqp's own build uses, so that the compiled step's solver is the
Python step's to the last bit where the compilers agree.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
from pathlib import Path

from pybind11.setup_helpers import Pybind11Extension
from setuptools import setup
from setuptools.command.build_clib import build_clib

HERE = Path(__file__).resolve().parent
DAQP_VERSION = "0.11.0"  # = constraints.txt's daqp (tests/test_packaging.py checks it)
#: daqp's own flags (its setup.py), for the same rounding as its wheel
DAQP_FLAGS = ["-O3", "-DPROFILING", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math"]
DAQP_FILES = ["api", "avi", "auxiliary", "bnb", "daqp", "daqp_prox", "eq_elim", "factorization",
              "hierarchical", "presolve", "utils"]  # fmt: skip


def daqp_source() -> Path:
    """daqp's C sources (``csrc/src``, ``csrc/include``), unpacked under build/."""
    root = HERE / "build" / f"daqp-{DAQP_VERSION}"
    if (root / "csrc" / "include" / "daqp.h").exists():
        return root / "csrc"
    sdist = os.environ.get("QPCTRL_DAQP_SDIST")
    if sdist:
        archive = Path(sdist)
    else:
        target = HERE / "build" / "sdist"
        target.mkdir(parents=True, exist_ok=True)
        archive = target / f"daqp-{DAQP_VERSION}.tar.gz"
        if not archive.exists():
            subprocess.run(
                [sys.executable, "-m", "pip", "download", f"daqp=={DAQP_VERSION}", "--no-binary",
                 "daqp", "--no-deps", "--quiet", "-d", str(target)],
                check=True,
            )  # fmt: skip
    if not archive.exists():
        raise SystemExit(f"qpctrl: daqp's source distribution not found at {archive}")
    with tarfile.open(archive) as tar:
        members = [m for m in tar.getmembers() if "/csrc/" in m.name or m.name.endswith("LICENSE")]
        tar.extractall(HERE / "build", members=members, filter="data")
    if not (root / "csrc" / "include" / "daqp.h").exists():
        raise SystemExit(f"qpctrl: {archive} holds no daqp C sources (csrc/)")
    return root / "csrc"


def cmeel_prefix(package: str, marker: str) -> Path:
    """The ``cmeel.prefix`` folder (the pin and cmeel-eigen wheels' C++ tree) that holds ``marker``,
    beside the installed ``package``."""
    import importlib.util
    import site

    roots = []
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.origin:
        origin = Path(spec.origin).resolve()
        roots += [p for p in origin.parents if p.name == "cmeel.prefix"]
    roots += [Path(p) / "cmeel.prefix" for p in [*sys.path, *site.getsitepackages()] if p]
    for root in roots:
        if (root / marker).exists():
            return root
    raise SystemExit(f"qpctrl: no cmeel.prefix with {marker} (install {package}'s wheel)")


PIN = cmeel_prefix("pinocchio", "include/pinocchio/algorithm/jacobian.hpp")
EIGEN = cmeel_prefix("cmeel", "include/eigen3/Eigen/Core")


def relative(path: Path) -> str:
    return os.path.relpath(path, HERE)


class BuildDaqp(build_clib):
    """daqp's C files as a static library, with daqp's flags (build_clib takes no per-library
    flags, so they are set here)."""

    def build_libraries(self, libraries: list) -> None:  # type: ignore[type-arg]
        for name, info in libraries:
            objects = self.compiler.compile(
                info["sources"],
                output_dir=self.build_temp,
                include_dirs=info.get("include_dirs"),
                extra_postargs=[*DAQP_FLAGS, "-fPIC"],
                debug=self.debug,
            )
            self.compiler.create_static_lib(objects, name, output_dir=self.build_clib)


csrc = daqp_source()
setup(
    libraries=[
        (
            "qpctrl_daqp",
            {
                "sources": [relative(csrc / "src" / f"{f}.c") for f in DAQP_FILES],
                "include_dirs": [relative(csrc / "include")],
            },
        ),
    ],
    ext_modules=[
        Pybind11Extension(
            "qpctrl._step",
            [str(Path("csrc") / "step.cpp"), str(Path("csrc") / "dynamics.cpp")],
            depends=[str(Path("csrc") / "common.hpp")],
            include_dirs=[
                relative(csrc / "include"),
                str(PIN / "include"),
                str(EIGEN / "include" / "eigen3"),
            ],
            library_dirs=[str(PIN / "lib")],
            libraries=["pinocchio_default"],
            # pinocchio's own definitions (its CMake target's): the algorithms come from its library
            define_macros=[
                ("PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION", None),
                ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
                ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
            ],
            # found beside the extension in a wheel's site-packages; in an editable install the
            # library pinocchio's import loaded serves (qpctrl.control.compiled imports it first)
            runtime_library_dirs=["$ORIGIN/../cmeel.prefix/lib"],
            cxx_std=17,
            extra_compile_args=["-O3"],
        )
    ],
    cmdclass={"build_clib": BuildDaqp},
)
