"""Build of the native extension deburr.native._native (C++ soft-contact action model, csrc/).

It compiles against the C++ headers and libraries that the pinned pin / crocoddyl / eigenpy / coal wheels ship
under their cmeel prefix, so it needs those installed first and a non-isolated build
(``pip install --no-build-isolation -e .``, which setup.sh does). The translation units compile in parallel
with the system C++ compiler; the time taken is printed. Set DEBURR_SKIP_NATIVE=1 to skip the extension
(the Python backend then serves alone).
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
SOURCES = ["csrc/soft_contact.cpp", "csrc/bindings.cpp", "csrc/native_step.cpp",
           "csrc/collision_residual.cpp", "csrc/proximity.cpp", "csrc/fast_csqp.cpp"]
HEADERS = ["csrc/soft_contact.hpp", "csrc/native_step.hpp", "csrc/fast_csqp.hpp"]

# the compile definitions that the installed pinocchio / coal CMake targets export
DEFINES = [
    "PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION",
    "PINOCCHIO_WITH_COLLISION",
    "PINOCCHIO_WITH_HPP_FCL",
    "COAL_BACKWARD_COMPATIBILITY_WITH_HPP_FCL",
    "COAL_HAS_OCTOMAP",
    "COAL_HAVE_OCTOMAP",
    "OCTOMAP_MAJOR_VERSION=1",
    "OCTOMAP_MINOR_VERSION=10",
    "OCTOMAP_PATCH_VERSION=0",
    "BOOST_MPL_LIMIT_LIST_SIZE=30",
    "BOOST_MPL_LIMIT_VECTOR_SIZE=30",
    "BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
    "BOOST_FUSION_INVOKE_MAX_ARITY=12",
    "NDEBUG",
]
LIBS = ["mim_solvers", "crocoddyl", "pinocchio_collision", "pinocchio_default", "coal", "eigenpy",
        f"boost_python{sys.version_info.major}{sys.version_info.minor}", "boost_serialization"]


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


# The QP kernels (csrc/fast_csqp.cpp) use AVX2 and FMA where the building machine has them (the extension is built
# on the machine that runs it). EIGEN_MAX_ALIGN_BYTES=16 keeps Eigen's memory layout and allocation that of the
# SSE2 build of everything else (the pinned wheels included), as Eigen documents for mixing SIMD options.
SIMD_FLAGS = ({"csrc/fast_csqp.cpp": ["-mavx2", "-mfma", "-DEIGEN_MAX_ALIGN_BYTES=16"]}
              if {"avx2", "fma"} <= _cpu_flags() and not os.environ.get("DEBURR_NO_AVX") else {})


def cmeel_prefix() -> Path:
    out = subprocess.run([sys.executable, "-m", "cmeel", "cmake"], check=True, capture_output=True, text=True)
    prefix = Path(out.stdout.strip().splitlines()[-1])
    if not (prefix / "include" / "crocoddyl").is_dir():
        raise RuntimeError(f"no crocoddyl headers under the cmeel prefix {prefix}: install the pinned "
                           "dependencies first, then build with --no-build-isolation")
    if not (prefix / "include" / "eigen3" / "Eigen").is_dir():
        raise RuntimeError(f"no Eigen headers under {prefix}: install cmeel-eigen (pinned in pyproject.toml)")
    return prefix


class NativeBuildExt(build_ext):
    def build_extension(self, ext: Extension) -> None:
        import numpy

        prefix = cmeel_prefix()
        cxx = os.environ.get("CXX", "g++")
        include = [ROOT / "csrc", prefix / "include", prefix / "include" / "eigen3",
                   sysconfig.get_paths()["include"], numpy.get_include()]
        flags = ["-std=c++17", "-O3", "-fPIC", "-fvisibility=hidden", "-w"]
        flags += [f"-D{d}" for d in DEFINES] + [f"-I{p}" for p in include]
        build_dir = Path(self.build_temp) / "deburr_native"
        build_dir.mkdir(parents=True, exist_ok=True)
        target = Path(self.get_ext_fullpath(ext.name))
        target.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        procs, objects = [], []
        for src in SOURCES:
            obj = build_dir / (Path(src).stem + ".o")
            objects.append(obj)
            newest_input = max((ROOT / f).stat().st_mtime for f in [src, *HEADERS])
            if obj.exists() and obj.stat().st_mtime > newest_input and not self.force:
                continue  # up to date
            cmd = [cxx, *flags, *SIMD_FLAGS.get(src, []), "-c", str(ROOT / src), "-o", str(obj)]
            print("deburr:", shlex.join(cmd[:1] + [str(ROOT / src)]))
            procs.append((src, subprocess.Popen(cmd)))
        failed = [src for src, p in procs if p.wait() != 0]
        if failed:
            raise RuntimeError(f"compiling {failed} failed")
        libdir = prefix / "lib"
        link = [cxx, "-shared", *map(str, objects), "-o", str(target), f"-L{libdir}",
                f"-Wl,-rpath,{libdir}", *[f"-l{lib}" for lib in LIBS]]
        subprocess.run(link, check=True)
        print(f"deburr: native extension built in {time.perf_counter() - t0:.1f} s -> {target.name}")


SKIP_NATIVE = bool(os.environ.get("DEBURR_SKIP_NATIVE"))
if SKIP_NATIVE:
    print("deburr: DEBURR_SKIP_NATIVE is set, not building the native extension")

setup(
    ext_modules=[] if SKIP_NATIVE else [Extension("deburr.native._native", sources=SOURCES, depends=HEADERS)],
    cmdclass={"build_ext": NativeBuildExt},
)
