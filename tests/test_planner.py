"""PMPC: finds a known optimum, respects bounds, survives NaN, composes with TorchRL."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs import Compose, TransformedEnv

from envs.shadow_hand.env import make_env
from torchrl_energy.models import FourierGaussianModel
from torchrl_energy.motion import MotionPolicy, NominalMotion
from torchrl_energy.planners import PMPC
from torchrl_energy.transforms import EnergyAbstraction, MassFluctuationCost

MOTION = NominalMotion("z_lift")
SLIP = 0.05  # J of energy lost at zero force, decaying with F: slip(F) = SLIP exp(-F / 2)


def steady_state(force: torch.Tensor) -> torch.Tensor:
    """Energy state of the synthetic grasp: 1^T P^A = m P~^R + slip(F), P~^R = [0.1, 0, 0, 0]."""
    x = torch.zeros(*force.shape, 10, dtype=torch.float64)
    x[..., :3] = ((0.9 * 0.1 + SLIP * torch.exp(-force / 2)) / 3).unsqueeze(-1)
    x[..., 3] = 0.1
    return x


@pytest.fixture(scope="module")
def transitions():
    g = torch.Generator().manual_seed(0)
    n = 800
    prev_force = 15 * torch.rand(n, generator=g, dtype=torch.float64)
    x = steady_state(prev_force) + 1e-4 * torch.randn(n, 10, generator=g, dtype=torch.float64)
    u = torch.zeros(n, 7, dtype=torch.float64)
    u[:, :6] = MOTION.command(3 * torch.rand(n, generator=g, dtype=torch.float64))
    u[:, 6] = 15 * torch.rand(n, generator=g, dtype=torch.float64)
    xn = steady_state(u[:, 6]) + 1e-4 * torch.randn(n, 10, generator=g, dtype=torch.float64)
    return TensorDict({"energy": {"state": x}, "action": u, "next": {"energy": {"state": xn}}}, [n])


@pytest.fixture(scope="module")
def model(transitions):
    mdl = FourierGaussianModel(num_features=128)
    mdl.fit(transitions, iterations=100)
    return mdl


def state_td(batch=()):
    x0 = steady_state(torch.full(batch, 8.0, dtype=torch.float64)).float()
    return TensorDict(
        {
            "energy": {"state": x0, "mass_reference": torch.full((*batch, 1), 0.9)},
            "tactile": {"time": torch.zeros(*batch, 10)},
            "action": torch.zeros(*batch, 7),
        },
        batch,
    )


def fixed_weights(model, monkeypatch, particles=4):
    """Make the objective deterministic: every particle is the posterior mean."""
    mean = model._posterior()["mean"]
    monkeypatch.setattr(
        model,
        "sample_weights",
        lambda num, generator=None, dtype=None: mean.expand(num, *mean.shape),
    )


COST = MassFluctuationCost(energy_scale=0.01, effort_weight=1.0)


@pytest.mark.parametrize("method", ["cem", "gradient"])
def test_both_methods_find_the_optimal_constant_force(model, monkeypatch, method):
    fixed_weights(model, monkeypatch)
    planner = PMPC(
        model, COST, MOTION, method=method, knots=1, particles=4,
        iterations=8, candidates=128, gradient_steps=60, learning_rate=0.3, initial_force=8.0,
        max_force_change=None,
    )  # fmt: skip
    # brute force over constant forces on the same objective
    grid = torch.linspace(0, 15, 3001, dtype=torch.float64)
    td = state_td()
    velocity = planner._horizon_inputs(torch.zeros(()))
    weights = model.sample_weights(4)
    costs = planner.sequence_cost(
        td["energy", "state"], td["energy", "mass_reference"], velocity,
        grid[:, None].expand(-1, planner.horizon), weights,
    )  # fmt: skip
    best = grid[costs.argmin()].item()
    assert 2.0 < best < 13.0  # an interior optimum: slip falls and effort rises with F
    out = planner(td)
    assert out["action"][6].item() == pytest.approx(best, rel=0.02)
    assert not out["planner", "fallback"].item()


@pytest.mark.parametrize("batch", [(), (3,)])
def test_particle_rollouts_equal_the_models_own_prediction_chained(model, batch):
    """The planner's fused particle rollouts (standardisation folded into constants, all
    candidates in one matrix product per step) against the model's predict_with_weights chained
    step by step, clamped to the data's range, in float64."""
    planner = PMPC(model, COST, MOTION, particles=5, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    td = state_td(batch)
    x0 = td["energy", "state"].double() + 1e-3 * torch.randn(*batch, 10, generator=g).double()
    m_ref = td["energy", "mass_reference"]
    velocity = planner._horizon_inputs(torch.full(batch, 0.3, dtype=torch.float64))
    forces = 15 * torch.rand(*batch, 7, planner.horizon, generator=g, dtype=torch.float64)
    weights = model.sample_weights(5, generator=g)
    got = planner._particle_cost(planner._prepare(x0, m_ref, velocity, weights), forces)
    # reference, one step at a time: [P, *B, C, D]
    c, b = planner._terms(m_ref.double())  # [*B, J, D], [*B, J]
    x = x0.unsqueeze(-2).expand(*forces.shape[:-1], 10).expand(5, *forces.shape[:-1], 10)
    total = torch.zeros(5, *forces.shape[:-1], dtype=torch.float64)
    for h in range(planner.horizon):
        vel = velocity[..., h, :].unsqueeze(-2).expand(*forces.shape[:-1], 6)
        u = torch.cat([vel, forces[..., h : h + 1]], -1).expand(5, *forces.shape[:-1], 7)
        x = model.predict_with_weights(x, u, weights)
        x = torch.maximum(torch.minimum(x, model.state_max), model.state_min)
        e = (x.unsqueeze(-2) * c.unsqueeze(-3)).sum(-1) - b.unsqueeze(-2)  # [P, *B, C, J]
        total = total + (e * e).sum(-1)
    ale = torch.exp(2 * model.log_noise) * model.out_std**2
    total = total + planner.horizon * ((c**2) * ale).sum((-1, -2)).unsqueeze(-1)
    want = total.mean(0) / COST.energy_scale**2
    assert got.shape == (*batch, 7)
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("knots", [1, 3])
@pytest.mark.parametrize("batch", [(), (2,)])
def test_forward_mode_gradient_equals_autograd_through_the_rollout(model, knots, batch):
    """The gradient planner's forward-mode derivative of the particle cost (tangents carried
    along the rollout) against autograd's backward pass on the same rollout, in float64, with
    the state clamp active on part of the imagined states (its derivative is zero there)."""
    planner = PMPC(model, COST, MOTION, particles=5, knots=knots, dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    td = state_td(batch)
    x0 = td["energy", "state"].double()
    velocity = planner._horizon_inputs(torch.full(batch, 0.4, dtype=torch.float64))
    weights = model.sample_weights(5, generator=g)
    prep = planner._prepare(x0, td["energy", "mass_reference"], velocity, weights)
    # a narrower state range than the data's: the clamp binds on some steps and particles
    span = prep["hi"] - prep["lo"]
    prep["lo"], prep["hi"] = prep["lo"] + 0.3 * span, prep["hi"] - 0.3 * span
    ctx = {"prep": prep}
    knots_v = 2 + 10 * torch.rand(*batch, 4, knots, generator=g, dtype=torch.float64)
    cost, grad = planner._evaluate_with_grad(knots_v, ctx)
    leaf = knots_v.clone().requires_grad_(True)
    with torch.enable_grad():
        want = planner._evaluate(leaf, ctx)
        want.sum().backward()
    assert grad.shape == (*batch, 4, knots)
    torch.testing.assert_close(cost, want.detach(), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(grad, leaf.grad, rtol=1e-8, atol=1e-8)
    assert leaf.grad.abs().max() > 1e-3  # a real gradient, not zeros on both sides
    # the check covers the clamp: the data's own range gives another gradient
    wide = planner._prepare(x0, td["energy", "mass_reference"], velocity, weights)
    assert (planner._evaluate_with_grad(knots_v, {"prep": wide})[1] - grad).abs().max() > 1e-6


def test_gradient_planner_forward_mode_matches_autograd_planner(model):
    """The same planning call with the forward-mode gradient and with autograd's (the path the
    risk term takes, here with a zero-weight risk) chooses the same force."""
    fast = PMPC(model, COST, MOTION, method="gradient", dtype=torch.float64, seed=4)
    slow = PMPC(model, COST, MOTION, method="gradient", dtype=torch.float64, seed=4)
    slow.risk, slow.particles = 1e-300, 8  # a zero-effect risk term forces autograd
    a, b = fast(state_td((3,))), slow(state_td((3,)))
    torch.testing.assert_close(a["action"], b["action"], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("method", ["cem", "gradient"])
@pytest.mark.parametrize("bounds, active", [((6.5, 9.0), 6.5), ((1.0, 3.0), 3.0)])
def test_an_optimum_outside_the_bounds_gives_the_nearest_bound(model, method, bounds, active):
    """The objective falls towards its optimum (~5 N, see the brute force above) and rises past
    it, so the constrained optimum over an interval that excludes it is the bound nearest to it:
    exactly, for every batch element and every step of the plan (a check that F* merely lies
    inside the bounds is what the final clamp guarantees whatever the optimiser does)."""
    planner = PMPC(model, COST, MOTION, method=method, force_bounds=bounds, init_std=50.0,
                   max_force_change=None)  # fmt: skip
    out = planner(state_td((4,)))
    assert not out["planner", "fallback"].any()
    want = torch.full((4, 10), active)
    torch.testing.assert_close(out["action"][:, 6], want[:, 0], atol=1e-4, rtol=0)
    torch.testing.assert_close(out["planner", "plan"], want, atol=1e-4, rtol=0)


def test_nan_model_falls_back_to_the_last_safe_force(model):
    broken = copy.deepcopy(model)
    broken.out_mean.fill_(float("nan"))
    planner = PMPC(broken, COST, MOTION, initial_force=7.0)
    out = planner(state_td())
    assert out["planner", "fallback"].item()
    assert out["action"][6].item() == 7.0
    assert torch.isfinite(out["planner", "plan"]).all()


def test_no_mass_reference_falls_back_unless_a_prior_is_given(model):
    td = state_td()
    td["energy", "mass_reference"] = torch.zeros(1)
    out = PMPC(model, COST, MOTION, initial_force=6.0)(td.clone())
    assert out["planner", "fallback"].item() and out["action"][6].item() == 6.0
    out = PMPC(model, COST, MOTION, reference_prior=0.9)(td.clone())
    assert not out["planner", "fallback"].item()


def test_bad_settings_are_rejected_by_name(model):
    with pytest.raises(ValueError, match="planner.method"):
        PMPC(model, COST, MOTION, method="mppi")
    with pytest.raises(ValueError, match="planner.force_bounds"):
        PMPC(model, COST, MOTION, force_bounds=(5.0, 1.0))
    with pytest.raises(ValueError, match="planner.knots"):
        PMPC(model, COST, MOTION, knots=20)


def test_planner_in_env_rollout_with_warm_start_in_the_tensordict():
    env = make_env(mass=0.9, duration=1.0, seed=0)
    # a model of the real env's energy states, from a short random-force rollout
    from envs.shadow_hand.trials import collect_energy_trials

    data = collect_energy_trials(0.9, "z_lift", trials=1, force_range=(5.0, 10.0), duration=3.0)
    mdl = FourierGaussianModel(num_features=64, dtype=torch.float64)
    mdl.fit(data, iterations=20)
    planner = PMPC(mdl, MassFluctuationCost(effort_weight=0.1), MOTION, force_bounds=(2.0, 12.0),
                   reference_prior=0.9, candidates=16, iterations=2)  # fmt: skip
    tenv = TransformedEnv(
        env, Compose(EnergyAbstraction(), MassFluctuationCost(effort_weight=0.1), planner.primer())
    )
    policy = TensorDictSequential(MotionPolicy(MOTION, 0.1), planner)
    r = tenv.rollout(10, policy)
    force = r["action"][:, 6]
    assert ((force >= 2.0) & (force <= 12.0)).all()
    # the plan made at t is carried to t + 1 and restarts with the episode
    assert not r["planner", "warm"][0].item() and r["planner", "warm"][1:].all()
    assert r["next", "planner", "has_plan"].all()
    torch.testing.assert_close(r["next", "planner", "plan"][:-1], r["planner", "plan"][:-1])
    td = tenv.reset()
    assert not td["planner", "has_plan"].any()


def test_force_rate_limit_bounds_the_change_per_step(model):
    planner = PMPC(model, COST, MOTION, initial_force=12.0, max_force_change=1.5)
    out = planner(state_td())  # the optimum (~5 N) is far below: it may only step down 1.5 N
    # the constrained optimum is the limit itself, and a constant plan (knots=1) is bound by its
    # first step's limit: 12 - 1.5 everywhere
    assert out["action"][6].item() == pytest.approx(10.5, abs=1e-5)
    torch.testing.assert_close(out["planner", "plan"], torch.full((10,), 10.5), atol=1e-5, rtol=0)


def closed_loop(planner, steps: int) -> list[float]:
    """Forces of ``steps`` planning calls, each warm-started from the previous call's plan (what
    the primer carries from step to step in an env)."""
    td, forces = state_td(), []
    for _ in range(steps):
        out = planner(td.clone())
        forces.append(out["action"][6].item())
        td["planner", "plan"] = out["planner", "plan"]
        td["planner", "has_plan"] = out["planner", "has_plan"]
    return forces


@pytest.mark.parametrize("method", ["cem", "gradient"])
def test_force_rises_by_max_force_change_but_falls_by_max_force_decrease(model, method):
    """Squeeze fast, release slowly: from 12 N, far above the optimum (~5 N), F* falls by exactly
    max_force_decrease = 0.5 N a step; from 1 N, far below it, it rises by max_force_change =
    2 N a step until it is within 2 N of the optimum."""
    kw = dict(method=method, max_force_change=2.0, max_force_decrease=0.5, gradient_steps=10)
    down = closed_loop(PMPC(model, COST, MOTION, initial_force=12.0, **kw), 4)
    assert down == pytest.approx([11.5, 11.0, 10.5, 10.0], abs=1e-4)
    up = closed_loop(PMPC(model, COST, MOTION, initial_force=1.0, **kw), 2)
    assert up == pytest.approx([3.0, 5.0], abs=1e-4)
    # and a plan's own steps stay inside the cumulative limits around the force applied last
    out = PMPC(model, COST, MOTION, initial_force=12.0, knots=None, **kw)(state_td())
    plan = out["planner", "plan"].double()
    h = torch.arange(1, 11, dtype=torch.float64)
    assert (plan >= 12.0 - 0.5 * h - 1e-5).all()
    assert (plan <= torch.clamp(12.0 + 2.0 * h, max=15.0) + 1e-5).all()
    if method == "gradient":  # every knot's gradient points down: projected onto its limit
        assert plan[0].item() == pytest.approx(11.5, abs=1e-4)
    # (CEM's 64 x 4 candidates over 10 free knots land within 0.9 N of it, by the draw)


@pytest.mark.parametrize("method", ["cem", "gradient"])
def test_moment_matched_uncertainty_finds_the_optimum_of_its_objective(model, method):
    planner = PMPC(
        model, COST, MOTION, method=method, uncertainty="moments", horizon=3,
        candidates=32, elites=4, iterations=6, gradient_steps=40, learning_rate=0.3,
        force_bounds=(2.0, 12.0), initial_force=8.0, max_force_change=None,
    )  # fmt: skip
    # brute force over constant forces on the exact moment-matched expected cost
    grid = torch.linspace(2.0, 12.0, 201, dtype=torch.float64)
    td = state_td()
    velocity = planner._horizon_inputs(torch.zeros(()))
    costs = planner.sequence_cost(
        td["energy", "state"], td["energy", "mass_reference"], velocity,
        grid[:, None].expand(-1, planner.horizon),
    )  # fmt: skip
    best = grid[costs.argmin()].item()
    assert 3.0 < best < 11.0  # interior: the bounds play no part
    out = planner(td)
    assert not out["planner", "fallback"].item()
    assert out["action"][6].item() == pytest.approx(best, abs=0.15)
    # within 1% of the best constant force's cost (40 Adam steps stop 0.3% above it)
    assert out["planner", "expected_cost"].item() <= costs.min().item() * 1.01


@pytest.mark.parametrize("method", ["cem", "gradient"])
def test_knots_give_a_piecewise_linear_plan_through_the_knot_values(model, method):
    """knots=4 over H=10: knots at steps 0, 3, 6, 9 (evenly spaced, the first and the last), the
    plan linear between them; the emitted force is the plan's first step, i.e. the first knot."""
    planner = PMPC(model, COST, MOTION, method=method, knots=4, initial_force=8.0,
                   max_force_change=2.0, gradient_steps=5)  # fmt: skip
    assert planner.knot_index == [0, 3, 6, 9]
    out = planner(state_td())
    plan = out["planner", "plan"].double()
    knots = plan[[0, 3, 6, 9]]
    steps = torch.arange(10, dtype=torch.float64)
    segment = torch.clamp((steps / 3).floor().long(), max=2)  # step 9 closes the last segment
    frac = steps / 3 - segment
    want = knots[segment] * (1 - frac) + knots[segment + 1] * frac
    torch.testing.assert_close(plan, want, atol=1e-5, rtol=0)
    assert out["action"][6].item() == plan[0].item()
    # the knots are free: this plan is not a constant one
    assert (knots.max() - knots.min()).item() > 0.01
    # one knot: a constant plan
    flat = PMPC(model, COST, MOTION, method=method, knots=1, initial_force=8.0)(state_td())
    assert torch.equal(flat["planner", "plan"], flat["planner", "plan"][:1].expand(10))


@pytest.fixture(scope="module")
def uncertain_model(model, transitions):
    """The same kernel, its posterior on the transitions with F* >= 6 N only: below 6 N it has
    seen no slip at all, its mean reverts to the average change (an optimistic slip) and its
    weight samples disagree."""
    mdl = copy.deepcopy(model)
    mdl.fit(transitions[transitions["action"][:, 6] >= 6.0], optimize=False, refit_scalers=False)
    return mdl


def test_risk_averse_planning_pays_for_force_where_the_model_is_sure(uncertain_model, monkeypatch):
    """risk = 0 trusts the optimistic mean below the data (its optimum lies at their edge, 6 N,
    or below it, by the draw); risk = 1 (mean + 1 std of the total cost over particles) plans a
    force inside the data, at least 1 N higher, on every draw of 128 particles. Each equals the
    brute-force optimum of its own objective over the same particles."""
    mdl = uncertain_model
    td = state_td()
    grid = torch.linspace(0.5, 15.0, 291, dtype=torch.float64)
    for seed in range(4):
        weights = mdl.sample_weights(128, generator=torch.Generator().manual_seed(seed))
        monkeypatch.setattr(
            mdl, "sample_weights", lambda num, generator=None, dtype=None, w=weights: w[:num]
        )
        found = {}
        for risk in (0.0, 1.0):
            planner = PMPC(mdl, COST, MOTION, risk=risk, particles=128, candidates=64,
                           iterations=6, initial_force=8.0, max_force_change=None)  # fmt: skip
            costs = planner.sequence_cost(
                td["energy", "state"], td["energy", "mass_reference"],
                planner._horizon_inputs(torch.zeros(())), grid[:, None].expand(-1, 10), weights,
            )  # fmt: skip
            out = planner(td.clone())
            found[risk] = out["action"][6].item()
            # the planner's force is (as good as) the best constant force of its objective
            assert out["planner", "expected_cost"].item() <= costs.min().item() * 1.01, risk
        assert found[1.0] >= 6.0, (seed, found)
        assert found[1.0] - found[0.0] > 1.0, (seed, found)


def test_the_gradient_planners_adam_step_is_torch_adam_float_for_float():
    """The planner's own Adam update gives the same floats as ``torch.optim.Adam`` (defaults)
    over a run of steps, on a batch of decisions, float64 and float32."""
    from torchrl_energy.planners.pmpc import _adam_step

    gen = torch.Generator().manual_seed(3)
    for dtype in (torch.float64, torch.float32):
        start = torch.randn(4, 3, generator=gen, dtype=dtype) * 5
        grads = [torch.randn(4, 3, generator=gen, dtype=dtype) * 10**k for k in (-3, 0, 2, 1, 0)]
        ref = start.clone()
        opt = torch.optim.Adam([ref], lr=0.7)
        ours, moments = start.clone(), (torch.zeros_like(start), torch.zeros_like(start))
        for step, g in enumerate(grads, 1):
            ref.grad = g.clone()
            opt.step()
            _adam_step(ours, g, moments, step, 0.7)
            assert torch.equal(ours, ref), (dtype, step)
        assert not torch.equal(ours, start)
