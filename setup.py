"""Build script. The package metadata lives in setup.cfg; this only adds the optional compiled buffer kernels."""

import sys

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "sb3_forger.forger._kernels",
            ["sb3_forger/forger/_kernels.c"],
            # gcc/clang style flag; MSVC (the compiler on win32) has its own optimisation defaults
            extra_compile_args=[] if sys.platform == "win32" else ["-O3"],
            # without a compiler the install still succeeds and the buffers use their numpy implementations
            optional=True,
        )
    ],
)
