"""Build of the optional compiled loop, ``scgp_robust._lean_native``.

Everything else about the package is in ``pyproject.toml``. The extension
is optional: without a C++17 compiler the install still succeeds and the
adapters run their numpy loop (same steps, about five times slower).
"""

from pybind11.setup_helpers import Pybind11Extension, build_ext
from setuptools import setup

setup(
    ext_modules=[
        Pybind11Extension(
            "scgp_robust._lean_native",
            ["scgp_robust/_native/lean.cpp"],
            # Included by lean.cpp: the essential matrix's solver and polish,
            # and the Levenberg-Marquardt polish E and F share.
            depends=["scgp_robust/_native/essential.hpp", "scgp_robust/_native/sampson_lm.hpp"],
            cxx_std=17,
            # -fno-trapping-math: the residual passes end in a select (inf
            # behind the camera) after a division, which GCC only vectorizes
            # when FP operations may be speculated; nothing reads FP flags.
            extra_compile_args=["-O3", "-fopenmp-simd", "-fno-trapping-math"],
            optional=True,
        )
    ],
    cmdclass={"build_ext": build_ext},
)
