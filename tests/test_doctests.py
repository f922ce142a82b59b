"""The ``Examples:`` blocks of the transforms run as doctests (the way torchrl's transforms do).

Run from here rather than by ``--doctest-modules`` so that ``make test`` (testpaths = tests) picks
them up without collecting every module of the package (some import Hydra, MuJoCo or rerun).
"""

from __future__ import annotations

import doctest
import importlib
import inspect

import pytest

import torchrl_energy.transforms as transforms

MODULES = [
    "torchrl_energy.transforms",
    "torchrl_energy.transforms.energy",
    "torchrl_energy.transforms.cost",
    "torchrl_energy.transforms.observed",
]


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name):
    module = importlib.import_module(name)
    flags = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS
    result = doctest.testmod(module, optionflags=flags, raise_on_error=False, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"


def test_every_public_transform_has_an_example():
    from torchrl.envs.transforms import Transform

    missing = [
        n
        for n in transforms.__all__
        if inspect.isclass(obj := getattr(transforms, n))
        and issubclass(obj, Transform)
        and ">>>" not in (obj.__doc__ or "")
    ]
    assert not missing, f"public transforms without an Examples: block: {missing}"
