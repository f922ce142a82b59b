"""docs/ARCHITECTURE.md stays true: its keys table against the env specs and the transforms' key
constants, its layer rules against the imports, and no pointer to a design document outside it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv

from envs.shadow_hand.env import make_env
from envs.specs import grasp_env_specs
from torchrl_energy.models import FourierGaussianModel
from torchrl_energy.motion import NominalMotion
from torchrl_energy.planners import PMPC
from torchrl_energy.transforms import (
    DISSIPATION_CARRY_KEYS,
    DISSIPATION_KEYS,
    ENERGY_CARRY_KEYS,
    ENERGY_KEYS,
    OBSERVED_CARRY_KEYS,
    OBSERVED_KEYS,
    EnergyAbstraction,
    MassFluctuationCost,
    ObjectObservedState,
)

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "ARCHITECTURE.md"
ROW = re.compile(
    r"^\|\s*`(?P<key>[^`]+)`\s*\|\s*`\[(?P<shape>[^\]]*)\]`\s*\|\s*(?P<type>[^|]+?)\s*\|"
)


def keys_table() -> dict[tuple[str, ...], tuple[tuple, str]]:
    """{key: (symbolic shape, type)} from the table between the keys-table markers."""
    text = DOC.read_text()
    body = text.split("<!-- keys-table:begin -->")[1].split("<!-- keys-table:end -->")[0]
    rows = {}
    for line in body.splitlines():
        m = ROW.match(line)
        if m is None:
            continue
        key = ast.literal_eval(m["key"])
        key = (key,) if isinstance(key, str) else tuple(key)
        shape = tuple(int(d) if d.strip().isdigit() else d.strip() for d in m["shape"].split(","))
        assert key not in rows, f"{key} twice in the table"
        rows[key] = (shape, m["type"])
    assert len(rows) > 30, "the keys table did not parse"
    return rows


TABLE = keys_table()


def taxel_rows(writer: str = "env (taxels)") -> set[tuple[str, ...]]:
    """The rows the table attributes to ``writer``: envs with taxel arrays by default."""
    body = DOC.read_text().split("<!-- keys-table:begin -->")[1].split("<!-- keys-table:end -->")[0]
    out = set()
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if ROW.match(line) and len(cells) > 4 and cells[4] == writer:
            key = ast.literal_eval(cells[0].strip("`"))
            out.add((key,) if isinstance(key, str) else tuple(key))
    return out


TAXEL_ROWS = taxel_rows()
DISSIPATION_ROWS = taxel_rows("EnergyAbstraction (dissipation=True)")
ENV_GROUPS = ("tactile", "proprio", "privileged", "action", "reward", "done", "terminated")
ENV_GROUPS += ("truncated",)


def concrete(shape: tuple, sizes: dict[str, int]) -> tuple[int, ...]:
    return tuple(sizes[d] if isinstance(d, str) else d for d in shape)


def type_of(dtype: torch.dtype) -> set[str]:
    if dtype == torch.bool:
        return {"bool"}
    return {"float", str(dtype).removeprefix("torch.")}


def leaves(spec) -> dict[tuple[str, ...], object]:
    out = {}
    for k, s in spec.items(True, True):
        out[(k,) if isinstance(k, str) else tuple(k)] = s
    return out


@pytest.fixture(scope="module")
def sim():
    env = make_env()
    sizes = {
        "W": env.window,
        "F": env.n_fingers,
        "J": env.observation_spec["proprio", "qpos"].shape[-1],
    }
    return env, sizes


def assert_documented(specs: dict, sizes: dict[str, int], where: str) -> None:
    for k, spec in specs.items():
        assert k in TABLE, f"{where} emits {k}, which docs/ARCHITECTURE.md does not list"
        shape, typ = TABLE[k]
        assert concrete(shape, sizes) == tuple(spec.shape), (k, shape, spec.shape)
        assert typ in type_of(spec.dtype), (k, typ, spec.dtype)


def env_specs(env) -> dict:
    out = {}
    for name in ("full_observation_spec", "full_action_spec", "full_reward_spec", "full_done_spec"):
        out.update(leaves(getattr(env, name)))
    return out


def test_every_key_of_the_sim_env_is_in_the_table_with_its_shape_and_type(sim):
    env, sizes = sim
    emitted = env_specs(env)
    assert_documented(emitted, sizes, "the sim env")
    with_taxels = env_specs(make_env(taxels=True))
    assert_documented(with_taxels, sizes, "the sim env with taxels")
    assert set(with_taxels) - set(emitted) == TAXEL_ROWS, "the taxel rows are what taxels add"
    # and every row the table attributes to the env is one the env emits
    for k in TABLE:
        if k[0] in ENV_GROUPS:
            assert k in with_taxels, f"the table lists {k} for the env, which the sim env lacks"


def test_grasp_env_specs_shared_with_the_hardware_env_match_the_table(sim):
    _, sizes = sim
    for slip in (False, True):
        specs = grasp_env_specs(
            sizes["W"], sizes["F"], sizes["J"], 0.5, 3.0, 15.0, torch.float32, slip=slip
        )
        out = {}
        for name in ("observation_spec", "done_spec"):
            out.update(leaves(specs[name]))
        out[("action",)] = specs["action_spec"]
        out[("reward",)] = specs["reward_spec"]
        assert_documented(out, sizes, "grasp_env_specs")
        assert (("tactile", "slip_velocity") in out) == slip


def test_the_transforms_key_constants_are_the_tables_rows(sim):
    _, sizes = sim
    groups = [
        (("energy",), {**ENERGY_KEYS, **DISSIPATION_KEYS}),
        (("energy", "carry"), {**ENERGY_CARRY_KEYS, **DISSIPATION_CARRY_KEYS}),
        (("observed",), OBSERVED_KEYS),
        (("observed", "carry"), OBSERVED_CARRY_KEYS),
    ]
    for prefix, constant in groups:
        documented = {k[len(prefix) :]: v for k, v in TABLE.items() if k[: len(prefix)] == prefix}
        documented = {k: v for k, v in documented.items() if len(k) == 1}  # not deeper groups
        assert set(documented) == {(n,) for n in constant}, prefix
        for name, tail in constant.items():
            assert documented[(name,)][0] == tuple(tail), (prefix, name)


def test_the_transformed_env_emits_what_the_table_says(sim):
    env = TransformedEnv(
        make_env(), Compose(EnergyAbstraction(), MassFluctuationCost(), ObjectObservedState())
    )
    _, sizes = sim
    emitted = env_specs(env)
    assert_documented(emitted, sizes, "the transformed env")
    for k in TABLE:
        if k[0] in ("energy", "observed") and k not in DISSIPATION_ROWS:
            assert k in emitted, f"the table lists {k}, which the transforms do not emit"


def test_the_dissipation_option_emits_what_the_table_says(sim):
    _, sizes = sim

    def emitted(dissipation: bool) -> dict:
        transforms = Compose(EnergyAbstraction(dissipation=dissipation), MassFluctuationCost())
        return env_specs(TransformedEnv(make_env(taxels=True), transforms))

    plain, more = emitted(False), emitted(True)
    assert DISSIPATION_ROWS == {("energy", k) for k in DISSIPATION_KEYS} | {
        ("energy", "carry", k) for k in DISSIPATION_CARRY_KEYS
    }
    assert set(more) - set(plain) == DISSIPATION_ROWS, "the option's rows are what it adds"
    # the state's row gives [10] and, in its meaning, the [11] of the option
    state = ("energy", "state")
    assert more.pop(state).shape == (11,) and "`[11]` with `dissipation=True`" in DOC.read_text()
    assert_documented(more, sizes, "the transformed env with dissipation=True")


def test_the_planner_keys_are_the_tables_rows():
    planner = PMPC(
        FourierGaussianModel(num_features=8), MassFluctuationCost(), NominalMotion("z_lift")
    )
    written = {tuple(k) for k in planner.out_keys if not isinstance(k, str)}
    assert written == {k for k in TABLE if k[0] == "planner"}
    primer = leaves(planner.primer().primers)
    assert_documented(primer, {"H": planner.horizon}, "PMPC.primer()")


def _imports(path: Path, module_level_only: bool) -> set[str]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if module_level_only else ast.walk(tree)
    names = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_layers_torchrl_energy_never_imports_envs_and_envs_compute_no_energy():
    for path in sorted((ROOT / "torchrl_energy").rglob("*.py")):
        bad = {n for n in _imports(path, False) if n == "envs" or n.startswith("envs.")}
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"
    for path in sorted((ROOT / "envs").rglob("*.py")):
        bad = {
            n
            for n in _imports(path, True)
            if n.startswith(("torchrl_energy.energy", "torchrl_energy.transforms"))
        }
        assert not bad, f"{path.relative_to(ROOT)} imports {bad} at module level"
    reward = make_env().rollout(2)["next", "reward"]
    assert torch.equal(reward, torch.zeros_like(reward))  # the env's own reward: no energy


# Modules owned by work in progress elsewhere whose docstrings still point outside the repository
# (to the keys, now in docs/ARCHITECTURE.md; to physics notes); their owners replace the pointers,
# then this set empties.
PENDING: set[str] = set()  # files allowed to point outside the repo: none


def test_nothing_points_to_a_design_document_outside_the_repository():
    files = [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]
    for folder in ("torchrl_energy", "envs", "tests", "benchmarks", "recipes"):
        files += [p for p in (ROOT / folder).rglob("*") if p.suffix in {".py", ".md", ".yaml"}]
    offenders = [
        str(p.relative_to(ROOT))
        for p in files
        if p.is_file()
        and p != Path(__file__).resolve()
        and re.search(r"DESIGN\.md|\.\./shared|shared/", p.read_text(errors="ignore"))
    ]
    assert sorted(set(offenders) - PENDING) == []
    assert "docs/ARCHITECTURE.md" in (ROOT / "README.md").read_text()
