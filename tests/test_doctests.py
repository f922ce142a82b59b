"""The ``Examples:`` blocks of the package run as doctests (the way torchrl's transforms do).

Run from here rather than by ``--doctest-modules`` so that ``make test`` (testpaths = tests) picks
them up. Every module of the package is found by walking it, so a new module's examples run and
its public classes are checked without editing this file.
"""

from __future__ import annotations

import dataclasses
import doctest
import importlib
import inspect
import pkgutil

import pytest

import torchrl_energy
import torchrl_energy.transforms as transforms


def _modules() -> list[str]:
    """Every module of the package, private ones (``_common``) included for their doctests."""
    found = pkgutil.walk_packages(torchrl_energy.__path__, f"{torchrl_energy.__name__}.")
    return sorted([torchrl_energy.__name__, *(m.name for m in found)])


MODULES = _modules()

# public classes without an Examples: block, by qualified name, and why
NO_EXAMPLE = {
    "torchrl_energy.errors.CheckpointError": "an exception type: raised by the library, not built",
    "torchrl_energy.errors.ConfigError": "an exception type: raised by the library, not built",
    "torchrl_energy.errors.EnvFault": "an exception type: raised by the library, not built",
    "torchrl_energy.loop.LearningRun": "a whole learning run (a simulated hand, trials, a run "
    "directory): minutes, not a doctest; tests/test_loop.py runs it",
    "torchrl_energy.parallel.SleepingParallelEnv": "starts worker processes around simulated "
    "hands (seconds, both cores); tests/test_env.py and test_transforms.py run it",
    "torchrl_energy.rl.ppo.PPORun": "a whole PPO run (a simulated hand, iterations, a run "
    "directory); tests/test_rl.py runs it, examples/ppo_energy_reward.py shows the pieces",
    "torchrl_energy.rl.sac.SACRun": "a whole SAC run (a simulated hand, iterations, a run "
    "directory); tests/test_sac.py runs it",
}
# the recipe schema's dataclasses are documented field by field in recipes/ and validated by
# config.validate(); a class of this module that is not a dataclass still needs an example
SCHEMA_MODULE = "torchrl_energy.config"


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name):
    module = importlib.import_module(name)
    flags = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS
    result = doctest.testmod(module, optionflags=flags, raise_on_error=False, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"


def _private(module: str) -> bool:
    return any(part.startswith("_") for part in module.split("."))


def _public_classes(name: str) -> list[str]:
    """Qualified names of the classes a module exports (``__all__``) and defines itself:
    re-exports (``models.FourierGaussianModel``, ``loop.CheckpointError``) are checked where
    they are defined, unless that is a private module (then here)."""
    module = importlib.import_module(name)
    names = getattr(module, "__all__", [n for n in vars(module) if not n.startswith("_")])
    return [
        f"{name}.{n}"
        for n in names
        if inspect.isclass(obj := getattr(module, n))
        and (obj.__module__ == name or _private(obj.__module__))
    ]


@pytest.mark.parametrize("name", [m for m in MODULES if not _private(m)])
def test_every_public_class_has_an_example(name):
    missing = []
    for qualname in _public_classes(name):
        obj = getattr(importlib.import_module(name), qualname.rsplit(".", 1)[-1])
        if qualname in NO_EXAMPLE or (name == SCHEMA_MODULE and dataclasses.is_dataclass(obj)):
            continue
        doc = inspect.getdoc(obj) or ""
        if "Examples:" not in doc or ">>>" not in doc.split("Examples:", 1)[1]:
            missing.append(qualname)
    assert not missing, f"public classes without an Examples: block: {missing}"


def test_exceptions_are_current():
    """Every listed exception still names a public class that has no example."""
    public = {q for m in MODULES if not _private(m) for q in _public_classes(m)}
    stale = sorted(set(NO_EXAMPLE) - public)
    assert not stale, f"NO_EXAMPLE names classes that are gone or no longer exported: {stale}"
    for qualname in NO_EXAMPLE:
        module, attr = qualname.rsplit(".", 1)
        doc = inspect.getdoc(getattr(importlib.import_module(module), attr)) or ""
        assert ">>>" not in doc, f"{qualname} has an example now: drop it from NO_EXAMPLE"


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
