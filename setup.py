"""Builds the optional C kernels of the MPC (coorgrasp_rt/_kernels.c); everything else is in pyproject.toml.

`optional=True`: without a C compiler the install still succeeds and the controller uses the numpy twins
in coorgrasp_rt/kernels.py (same results, slower; `coorgrasp bench mpc` says which ran).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "coorgrasp_rt._kernels",
            sources=["coorgrasp_rt/_kernels.c"],
            optional=True,
        )
    ]
)
