"""Probabilistic MPC for the grasp force (paper eq. 8): CEM and gradient planners.

Each control step, ``PMPC`` chooses the force sequence F*_{t..t+H-1} that minimises the expected
mass-fluctuation cost (``MassFluctuationCost``) of the energy states the learned
``FourierGaussianModel`` predicts, while the nominal motion fixes the velocity part of u for every
future step. It writes ``action[..., 6]`` = the first force (the velocity part, written by a
``MotionPolicy`` before it, is left alone).

Uncertainty: ``"particles"`` rolls every candidate out under P posterior weight samples (drawn
once per call and shared by all candidates: common random numbers), the aleatoric noise entering
the cost in closed form; ``"moments"`` chains the exact moment matching (mean and covariance;
the cost expectation is then exact per step). Imagined particle states are kept inside the
range of states in the model's data (a chained delta model drifts where it has no data). A
risk term adds ``risk`` x the std of the total cost across particles (particles only). The plan
may change by at most ``max_force_change`` N per step from the force applied last.

Methods: ``"cem"`` samples candidate sequences from a Gaussian in force units, clipped to the
bounds, keeps the elites, refits mean and std (with a floor ``min_std``), warm-started from the
previous plan shifted by one step. ``"gradient"`` runs Adam on the sequence through the
differentiable rollout, projecting to the bounds after each step; with particles and no risk term
the gradient is carried forward along the rollout (one tangent per knot, no autograd graph),
otherwise autograd computes it (the planner opens ``torch.enable_grad()`` itself: collectors run
policies under no_grad).

Safety: the emitted force is always inside ``force_bounds``; if the optimisation yields a
non-finite value, or no mass reference exists yet (m_ref <= 0 and no ``reference_prior``: the
residual has nothing to be measured against, and ``MassFluctuationCost`` is then the effort term
alone, which the lowest force minimises), it emits the last safe force (the previous plan's next
force, or ``initial_force``) and sets ``("planner", "fallback")``.

Warm start lives in the tensordict: ``("planner", "plan")`` [H] and ``("planner", "has_plan")``
[1], registered on the env by ``PMPC.primer()`` (a ``TensorDictPrimer``: zero at every reset). The
planner reads the carried plan from the root entry and replaces it with the new one; the primer
copies it into ``"next"`` and ``step_mdp`` carries it on. Without the primer the planner simply
starts cold every step.
"""

from __future__ import annotations

import math
import time

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs.transforms import TensorDictPrimer

from torchrl_energy.models.fourier import FourierGaussianModel
from torchrl_energy.motion import NominalMotion
from torchrl_energy.transforms import MassFluctuationCost

__all__ = ["PMPC"]


class PMPC(TensorDictModuleBase):
    """Probabilistic MPC over the grasp force (see the module docstring).

    Args:
        model: the fitted world model.
        cost: the mass-fluctuation cost (its scale and effort weight define the objective).
        motion: nominal motion supplying the velocity part of u over the horizon.
        method: ``"cem"`` or ``"gradient"``.
        uncertainty: ``"particles"`` or ``"moments"``.
        horizon: H steps of ``control_period`` s.
        force_bounds: hard bounds of F*, N.
        particles: P weight samples (``"particles"``).
        candidates, elites, iterations, init_std, min_std: CEM settings (forces in N).
        knots: the decision variable is the force at ``knots`` evenly spaced points of the
            horizon, linearly interpolated (1 = a constant force); None = all H forces.
        gradient_steps, learning_rate: gradient settings (Adam, lr in N). Few steps suffice in
            closed loop, where each plan starts from the previous one.
        risk: beta of mean + beta * std over particles.
        max_force_change: most F* may change per control step, N (None: unlimited); plans stay
            within this rate of the force applied last.
        max_force_decrease: a smaller limit for decreasing F* (release slowly, squeeze fast);
            None = ``max_force_change``.
        initial_force: the safe force before any plan exists, N.
        reference_prior: mass used where the episode has no reference yet (e.g. the previous
            trial's final estimate); None = fall back to the safe force there.
        seed: seeds the particle and CEM noise (a generator owned by the planner).
        dtype: of the particle rollouts (float32: half the cost of float64, ample for planning).
        cost_terms: None for the mass-fluctuation cost; otherwise a callable
            ``reference [*B, 1] -> (C [*B, J, D], b [*B, J])`` giving a per-step state cost
            sum_j (C_j x - b_j)^2 / s^2 (s = ``cost.energy_scale``) for the observed-state
            baselines; no mass reference is needed then.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.models import FourierGaussianModel
        >>> from torchrl_energy.motion import NominalMotion
        >>> from torchrl_energy.planners import PMPC
        >>> from torchrl_energy.transforms import MassFluctuationCost
        >>> g = torch.Generator().manual_seed(0)
        >>> x = torch.rand(64, 10, generator=g, dtype=torch.float64)
        >>> u = torch.rand(64, 7, generator=g, dtype=torch.float64) * torch.tensor([1.0] * 6 + [15])
        >>> data = TensorDict(
        ...     energy={"state": x}, action=u, next={"energy": {"state": x + 0.01 * u[:, 6:]}},
        ...     batch_size=[64],
        ... )
        >>> model = FourierGaussianModel(num_features=32, seed=0)
        >>> _ = model.fit(data, optimize=False)
        >>> planner = PMPC(
        ...     model, MassFluctuationCost(energy_scale=0.5, effort_weight=0.1),
        ...     NominalMotion("z_lift"), horizon=5, force_bounds=(2.0, 12.0), particles=4,
        ...     candidates=16, elites=4, iterations=2, max_force_change=2.0, initial_force=6.0,
        ... )
        >>> td = TensorDict(
        ...     energy={"state": x[:2].float(), "mass_reference": torch.tensor([[1.0], [0.0]])},
        ...     tactile={"time": torch.linspace(0.0, 0.1, 5).expand(2, 5)},  # s
        ...     action=torch.zeros(2, 7),  # a MotionPolicy before it writes action[..., :6]
        ...     batch_size=[2],
        ... )
        >>> out = planner(td)
        >>> out["action"].shape, out["planner", "plan"].shape  # plan: the warm start, [H]
        (torch.Size([2, 7]), torch.Size([2, 5]))
        >>> force = out["action"][:, 6]  # F*, N
        >>> bool(((force >= 2.0) & (force <= 12.0)).all())  # always inside force_bounds
        True
        >>> force  # row 0: at most 2 N from the initial 6 N; row 1: no mass reference yet
        tensor([8., 6.])
        >>> out["planner", "fallback"].squeeze(-1)  # row 1 kept the safe force
        tensor([False,  True])
    """

    def __init__(
        self,
        model: FourierGaussianModel,
        cost: MassFluctuationCost,
        motion: NominalMotion,
        method: str = "cem",
        uncertainty: str = "particles",
        horizon: int = 10,
        control_period: float = 0.1,
        force_bounds: tuple[float, float] = (0.0, 15.0),
        particles: int = 8,
        candidates: int = 64,
        elites: int = 8,
        iterations: int = 4,
        init_std: float = 3.0,
        min_std: float = 0.2,
        knots: int | None = 1,
        gradient_steps: int = 3,
        learning_rate: float = 1.0,
        risk: float = 0.0,
        max_force_change: float | None = 2.0,
        max_force_decrease: float | None = None,
        initial_force: float | None = None,
        reference_prior: float | None = None,
        seed: int = 0,
        dtype: torch.dtype = torch.float32,
        cost_terms=None,
        state_key: NestedKey = ("energy", "state"),
        reference_key: NestedKey = ("energy", "mass_reference"),
        time_key: NestedKey = ("tactile", "time"),
        action_key: NestedKey = "action",
        force_index: int = 6,
    ):
        super().__init__()
        if method not in ("cem", "gradient"):
            raise ValueError(f"planner.method must be 'cem' or 'gradient', got {method!r}")
        if uncertainty not in ("particles", "moments"):
            raise ValueError(
                f"planner.uncertainty must be 'particles' or 'moments', got {uncertainty!r}"
            )
        f_min, f_max = force_bounds
        if not (math.isfinite(f_min) and math.isfinite(f_max) and 0 <= f_min < f_max):
            raise ValueError(f"planner.force_bounds must be finite, 0 <= min < max: {force_bounds}")
        for name, v in (("horizon", horizon), ("particles", particles), ("iterations", iterations)):
            if int(v) < 1:
                raise ValueError(f"planner.{name} must be >= 1, got {v}")
        if not 1 <= elites <= candidates:
            raise ValueError(f"planner.elites must be in [1, candidates], got {elites}")
        self.model, self.cost, self.motion = model, cost, motion
        self.method, self.uncertainty = method, uncertainty
        self.horizon, self.control_period = int(horizon), control_period
        self.f_min, self.f_max = float(f_min), float(f_max)
        self.particles, self.candidates, self.elites = particles, candidates, elites
        self.iterations, self.init_std, self.min_std = iterations, init_std, min_std
        if knots is not None and not 1 <= knots <= horizon:
            raise ValueError(f"planner.knots must be in [1, horizon] or None, got {knots}")
        self.knots = horizon if knots is None else int(knots)
        interp, index = _interpolation(self.knots, self.horizon)
        self.register_buffer("interp", interp)  # [K, H]
        self.knot_index = index  # horizon steps at the knots
        # how the knots' bounds are read from the horizon's: a view for one knot
        self._knot_sel = slice(0, 1) if self.knots == 1 else torch.tensor(index)
        self.gradient_steps, self.learning_rate, self.risk = gradient_steps, learning_rate, risk
        self.initial_force = 0.5 * (f_min + f_max) if initial_force is None else initial_force
        self.initial_force = min(max(self.initial_force, self.f_min), self.f_max)
        self.reference_prior = reference_prior
        if max_force_change is not None and not max_force_change > 0:
            raise ValueError(
                f"planner.max_force_change must be > 0 N or None, got {max_force_change}"
            )
        self.max_force_change = max_force_change
        self.max_force_decrease = max_force_decrease if max_force_decrease else max_force_change
        self.generator = torch.Generator().manual_seed(seed)
        self._consts = None  # (the model's posterior cache, _constants' tensors)
        self.dtype = dtype
        self.cost_terms = cost_terms
        self.state_key, self.reference_key, self.time_key = state_key, reference_key, time_key
        self.action_key, self.force_index = action_key, force_index
        self.plan_key, self.has_plan_key = ("planner", "plan"), ("planner", "has_plan")
        self.fallback_key, self.cost_key = ("planner", "fallback"), ("planner", "expected_cost")
        self.warm_key = ("planner", "warm")  # this step's plan started from the previous one
        self.latency_key = ("planner", "latency")
        self.in_keys = [state_key, reference_key, time_key, action_key]
        self.out_keys = [
            action_key,
            self.fallback_key,
            self.cost_key,
            self.warm_key,
            self.latency_key,
            self.plan_key,
            self.has_plan_key,
        ]

    # --- env integration ---
    def primer(self) -> TensorDictPrimer:
        """Registers the warm-start keys on an env (reset to zero with every episode)."""
        return TensorDictPrimer(
            Composite(
                planner=Composite(
                    plan=Unbounded((self.horizon,), dtype=torch.float32),
                    has_plan=Binary(n=1, shape=(1,), dtype=torch.bool),
                )
            ),
            default_value=0.0,
        )

    # --- rollout and cost of force sequences ---
    def _horizon_inputs(self, t: torch.Tensor) -> torch.Tensor:
        """Velocity commands at the end of each future period: [*B, H, 6]."""
        k = torch.arange(1, self.horizon + 1, dtype=torch.float64)
        times = t.double().unsqueeze(-1) + k * self.control_period
        return self.motion.command(times)

    def sequence_cost(
        self,
        x0: torch.Tensor,
        m_ref: torch.Tensor,
        velocity: torch.Tensor,
        forces: torch.Tensor,
        weights: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Expected total cost of force sequences.

        ``x0`` [*B, D], ``m_ref`` [*B, 1], ``velocity`` [*B, H, 6], ``forces`` [*B, C, H];
        ``weights`` [P, D, M] for particles. Returns [*B, C].
        """
        model, dtype = self.model, self.model.dtype
        x0, m_ref = x0.to(dtype), m_ref.to(dtype)
        forces = forces.to(dtype)
        c_mat, c_off = self._terms(m_ref)  # [*B, J, D], [*B, J]
        c_mat, c_off = c_mat.unsqueeze(-3), c_off.unsqueeze(-2)  # over candidates
        s2 = self.cost.energy_scale**2
        effort = (self.cost.effort_weight * (forces / self.cost.force_scale) ** 2).sum(-1)
        if self.uncertainty == "moments":
            mean = x0.unsqueeze(-2).expand(*forces.shape[:-1], x0.shape[-1])
            cov = torch.zeros(*mean.shape, mean.shape[-1], dtype=dtype)
            total = torch.zeros(forces.shape[:-1], dtype=dtype)
            for h in range(self.horizon):
                vel = velocity[..., h, :].to(dtype).unsqueeze(-2).expand(*forces.shape[:-1], 6)
                u = torch.cat([vel, forces[..., h : h + 1]], -1)
                mean, cov = model.moment_match(mean, cov, u)
                e = (c_mat * mean.unsqueeze(-2)).sum(-1) - c_off  # [*B, C, J]
                var = torch.einsum(
                    "...ji,...ik,...jk->...j",
                    c_mat.expand(*cov.shape[:-2], -1, -1),
                    cov,
                    c_mat.expand(*cov.shape[:-2], -1, -1),
                )
                total = total + (e * e + var).sum(-1) / s2
            return total + effort
        return self._particle_cost(self._prepare(x0, m_ref, velocity, weights), forces) + effort

    def _terms(self, m_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(C [*B, J, D], b [*B, J]) of the per-step cost sum_j (C_j x - b_j)^2."""
        if self.cost_terms is None:  # the residual (and the dissipation, if weighted)
            return self.cost.terms(m_ref, self.model.state_dim)
        return self.cost_terms(m_ref)

    def _constants(self) -> dict:
        """The model's share of every planning call's particle rollouts, in the planner's dtype:
        computed once per model state (the model's posterior cache is rebuilt by every ``fit``,
        ``update`` and ``load_state_dict``, and these follow it).

        Features as one sine: sin(a + pi/2) = cos(a), and a last feature sin(pi/2) = 1 whose
        output weights are the mean delta (``_prepare``), so that a rollout step is two matrix
        products, one in-place sine and a clamp. The standardisation of the inputs is folded
        into the projection weights: ``wx`` (state) and ``wf`` (force) by the entries that change
        along a rollout, ``wv`` and ``off`` (velocity and the offsets) for what is fixed per
        call."""
        post = self.model._posterior()
        if self._consts is not None and self._consts[0] is post:
            return self._consts[1]
        model, dtype = self.model, self.dtype
        dx = model.state_dim
        w = model.omega / torch.exp(model.log_lengthscale)  # [K, d]
        s_in, m_in = model.in_std, model.in_mean
        wx = (w[:, :dx] / s_in[:dx]).T  # [D, K]
        wf = w[:, -1] / s_in[-1]  # [K]
        wv = (w[:, dx:-1] / s_in[dx:-1]).T  # [6, K]
        off = (m_in / s_in) @ w.T  # [K]
        quarter = off.new_full((1,), 0.5 * math.pi)
        consts = {
            "wx": torch.cat([wx, wx, wx.new_zeros(dx, 1)], -1),  # [D, M + 1]
            "wf": torch.cat([wf, wf, wf.new_zeros(1)]),  # [M + 1]
            "wv": torch.cat([wv, wv, wv.new_zeros(wv.shape[0], 1)], -1),  # [6, M + 1]
            "off": torch.cat([quarter - off, -off, quarter]),  # [M + 1]
            # standardised weight samples -> raw next-state deltas, and the mean delta
            "scale": model.out_std * math.sqrt(2.0 / model.num_features),  # [D]
            "bias": model.out_mean,  # [D]
            "ale": torch.exp(2 * model.log_noise) * model.out_std**2,  # [D]
            "lo": model.state_min,
            "hi": model.state_max,
        }
        consts = {k: v.to(dtype).contiguous() for k, v in consts.items()}
        self._consts = (post, consts)
        return consts

    def _prepare(self, x0, m_ref, velocity, weights) -> dict:
        """Constants of a planning call's particle rollouts (folded standardisation, see
        ``_constants``): ``weights`` [P, D, M] in the model's standardised units."""
        c, dtype = self._constants(), self.dtype
        p, dx = weights.shape[0], self.model.state_dim
        c_mat, c_off = self._terms(m_ref.to(self.model.dtype))  # [*B, J, D], [*B, J]
        c_mat, c_off = c_mat.to(dtype), c_off.to(dtype)
        m = weights.shape[-1]
        out = weights.new_empty(p, m + 1, dx, dtype=dtype)  # [P, M + 1, D]
        torch.mul(weights.to(dtype).transpose(-1, -2), c["scale"], out=out[:, :m])
        out[:, m] = c["bias"]
        return {
            "x0": x0.to(dtype),
            "wx": c["wx"],
            "wf": c["wf"],
            "proj_v": torch.matmul(velocity.to(dtype), c["wv"]).add_(c["off"]),  # [*B, H, M+1]
            "out": out,
            "c": c_mat,  # [*B, J, D]
            "b": c_off.unsqueeze(-2),  # [*B, 1, J]: over candidates
            "ale_cost": ((c_mat**2) * c["ale"]).sum((-1, -2)),  # [*B]
            "lo": c["lo"],
            "hi": c["hi"],
        }

    def _rollout_start(self, prep: dict, forces: torch.Tensor):
        """What both particle rollouts start from: the candidates' leading shape [*B, C], every
        step's phases without the state term [H, N, M + 1] and the start states [N, D], with the
        candidates of every batch element in one row dimension N."""
        forces = forces.to(prep["x0"].dtype)
        lead = forces.shape[:-1]  # [*B, C]
        n, dim = math.prod(lead), prep["x0"].shape[-1]
        # [H, *B, C, M + 1] in one op: the velocity's phases plus the force's
        phase = torch.addcmul(
            prep["proj_v"].movedim(-2, 0).unsqueeze(-2),
            forces.movedim(-1, 0).unsqueeze(-1),
            prep["wf"],
        ).reshape(self.horizon, n, -1)
        return lead, phase, prep["x0"].unsqueeze(-2).expand(*lead, dim).reshape(n, dim)

    def _cost_of_states(self, prep: dict, xs: list, lead) -> torch.Tensor:
        """Summed expected cost over the horizon per particle: [P, *B, C]."""
        states = torch.stack(xs)  # [H, P, N, D]
        states = states.reshape(*states.shape[:2], *lead, states.shape[-1])  # [H, P, *B, C, D]
        e = torch.matmul(states, prep["c"].transpose(-1, -2)).sub_(prep["b"])  # [.., J]
        total = e.square_().sum((0, -1))
        total = total.add_(self.horizon * prep["ale_cost"].unsqueeze(-1))
        return total.div_(self.cost.energy_scale**2)

    def _particle_cost(self, prep: dict, forces: torch.Tensor) -> torch.Tensor:
        """Mean (+ risk x std) over particles of the summed expected cost: [*B, C].

        The loop over the horizon is what a planning call spends its time in, so a step is four
        ops: the features' phases as one fused multiply-add onto the inputs' share computed once
        per call (``_rollout_start``), one in-place sine (``_constants``), one fused multiply-add
        for the next state and a clamp. The first step's features are shared by all particles,
        and the cost of all H imagined states is computed after the loop."""
        out = prep["out"]  # [P, M + 1, D]
        p, dim = out.shape[0], out.shape[-1]
        lead, phase, x0 = self._rollout_start(prep, forces)
        n, width = x0.shape[0], phase.shape[-1]
        wx, lo, hi = prep["wx"], prep["lo"], prep["hi"]
        grad = torch.is_grad_enabled()  # the sine's backward needs its input kept
        wx_p = wx.expand(p, *wx.shape)  # for the batched products (a view)
        # the first step starts every particle from the same state: its features are computed
        # once for all particles ([N, M + 1]), broadcast in the product
        proj = torch.addmm(phase[0], x0, wx)
        feat = proj.sin() if grad else proj.sin_()
        x = torch.baddbmm(x0.expand(p, n, dim), feat.expand(p, n, width), out).clamp_(lo, hi)
        xs = [x]
        for h in range(1, self.horizon):
            proj = torch.baddbmm(phase[h], x, wx_p)  # [P, N, M + 1]
            feat = proj.sin() if grad else proj.sin_()  # [cos, sin, 1] of the projections
            # imagined states stay inside the range seen in the data: a delta model chained over
            # the horizon otherwise drifts where it has no data and its costs are meaningless
            x = torch.baddbmm(x, feat, out).clamp_(lo, hi)
            xs.append(x)
        total = self._cost_of_states(prep, xs, lead)  # [P, *B, C]
        if self.risk and p > 1:
            return total.mean(0) + self.risk * total.std(0)
        return total.mean(0)

    # --- optimisers (over knot values [*B, K]; forces = knots @ interp) ---
    def _evaluate(self, knots: torch.Tensor, ctx: dict) -> torch.Tensor:
        forces = knots @ self.interp.to(knots.dtype)
        effort = (self.cost.effort_weight * (forces / self.cost.force_scale) ** 2).sum(-1)
        if self.uncertainty == "particles":
            return self._particle_cost(ctx["prep"], forces) + effort
        return self.sequence_cost(ctx["x0"], ctx["m_ref"], ctx["velocity"], forces)

    def _cem(self, mean: torch.Tensor, ctx: dict):
        std = torch.full_like(mean, self.init_std)
        lo, hi = ctx["knot_lo"], ctx["knot_hi"]
        inf = float("inf")
        best_cost = torch.full(mean.shape[:-1], inf, dtype=mean.dtype)
        best = mean.clone()
        for i in range(self.iterations):
            noise = torch.randn(
                *mean.shape[:-1], self.candidates, self.knots,
                generator=self.generator, dtype=mean.dtype,
            )  # fmt: skip
            cand = torch.clamp(
                mean.unsqueeze(-2) + std.unsqueeze(-2) * noise, lo.unsqueeze(-2), hi.unsqueeze(-2)
            )
            cand[..., 0, :] = torch.clamp(mean, lo, hi)  # the current mean stays a candidate
            costs = torch.nan_to_num(self._evaluate(cand, ctx), nan=inf, posinf=inf, neginf=inf)
            top = costs.topk(self.elites, dim=-1, largest=False)
            idx = top.indices.unsqueeze(-1).expand(*top.indices.shape, self.knots)
            elite = cand.gather(-2, idx)
            if i + 1 < self.iterations:  # the next iteration's search distribution
                mean = elite.mean(-2)
                if self.elites > 1:
                    std = elite.std(-2).clamp_min(self.min_std)
            improved = top.values[..., 0] < best_cost
            best = torch.where(improved.unsqueeze(-1), elite[..., 0, :], best)
            best_cost = torch.where(improved, top.values[..., 0], best_cost)
        return best, best_cost

    def _particle_cost_jvp(self, prep: dict, forces: torch.Tensor):
        """``_particle_cost`` and its derivative by the knots, in forward mode: [*B, C] and
        [*B, C, K].

        The decision has K (default 1) knots, so carrying K tangents of the imagined states
        along the rollout costs about one more rollout, with none of autograd's graph: the
        derivative of the features sin(proj) is cos(proj) times the tangent of the phases, and
        the clamp passes a derivative only where the state lies inside the data's range. Equal
        to autograd's gradient to round-off (tested); without the risk term only (its std over
        particles is not here)."""
        out = prep["out"]  # [P, M + 1, D]
        p, dim = out.shape[0], out.shape[-1]
        interp = self.interp.to(prep["x0"].dtype)  # [K, H]
        kn = interp.shape[0]
        lead, phase, x0 = self._rollout_start(prep, forces)
        n, width = x0.shape[0], phase.shape[-1]
        wx, lo, hi = prep["wx"], prep["lo"], prep["hi"]
        # the force's share of each step's phase tangent: [H, K, 1, 1, M + 1]
        dphase = (interp.T[:, :, None] * prep["wf"]).reshape(self.horizon, kn, 1, 1, width)
        wx_p = wx.expand(p, *wx.shape)
        # first step, shared by the particles (see ``_particle_cost``)
        proj = torch.addmm(phase[0], x0, wx)  # [N, M + 1]
        dfeat = torch.cos(proj) * dphase[0, :, 0]  # [K, N, M + 1]
        feat = proj.sin_()
        nxt = torch.baddbmm(x0.expand(p, n, dim), feat.expand(p, n, width), out)
        dx = torch.matmul(dfeat.unsqueeze(1), out)  # [K, P, N, D]
        x = nxt.clamp(lo, hi)
        dx.mul_(x == nxt)
        xs, dxs = [x], [dx]
        for h in range(1, self.horizon):
            proj = torch.baddbmm(phase[h], x, wx_p)  # [P, N, M + 1]
            dproj = torch.matmul(dx, wx).add_(dphase[h])  # [K, P, N, M + 1]
            dfeat = dproj.mul_(torch.cos(proj))
            feat = proj.sin_()
            nxt = torch.baddbmm(x, feat, out)
            dx = torch.matmul(dfeat, out).add_(dx)  # [K, P, N, D]
            x = nxt.clamp(lo, hi)
            dx.mul_(x == nxt)
            xs.append(x)
            dxs.append(dx)
        states = torch.stack(xs).reshape(self.horizon, p, *lead, dim)  # [H, P, *B, C, D]
        dstates = torch.stack(dxs, 1).reshape(kn, self.horizon, p, *lead, dim)
        ct = prep["c"].transpose(-1, -2)  # [*B, D, J]
        e = torch.matmul(states, ct).sub_(prep["b"])  # [H, P, *B, C, J]
        de = torch.matmul(dstates, ct)  # [K, H, P, *B, C, J]
        s2 = self.cost.energy_scale**2
        total = e.square().sum((0, -1)).add_(self.horizon * prep["ale_cost"].unsqueeze(-1))
        grad = 2 * (e * de).sum((1, -1)) / s2  # [K, P, *B, C]
        return total.div_(s2).mean(0), grad.mean(1).movedim(0, -1)

    def _evaluate_with_grad(self, knots: torch.Tensor, ctx: dict):
        """Cost [*B, C] and its gradient by the knots [*B, C, K] (forward mode)."""
        interp = self.interp.to(knots.dtype)
        forces = knots @ interp
        w, fs = self.cost.effort_weight, self.cost.force_scale
        effort = (w * (forces / fs) ** 2).sum(-1)
        cost, grad = self._particle_cost_jvp(ctx["prep"], forces)
        return cost + effort, grad + (2 * w / fs**2) * (forces @ interp.T)

    def _gradient(self, mean: torch.Tensor, ctx: dict):
        lo, hi = ctx["knot_lo"], ctx["knot_hi"]
        knots = torch.clamp(mean.detach(), lo, hi).clone()
        moments = (torch.zeros_like(knots), torch.zeros_like(knots))
        forward_mode = self.uncertainty == "particles" and not (self.risk and self.particles > 1)
        for step in range(1, self.gradient_steps + 1):
            if forward_mode:
                grad = self._evaluate_with_grad(knots.unsqueeze(-2), ctx)[1].squeeze(-2)
            else:  # moments, or the risk term: autograd through the rollout
                with torch.enable_grad():
                    leaf = knots.detach().requires_grad_(True)
                    self._evaluate(leaf.unsqueeze(-2), ctx).sum().backward()
                grad = leaf.grad
            _adam_step(knots, grad, moments, step, self.learning_rate)
            knots.copy_(torch.clamp(knots, lo, hi))
        final = self._evaluate(knots.unsqueeze(-2), ctx).squeeze(-1)
        return knots, final

    # --- policy ---
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        started = time.perf_counter()
        dtype = self.model.dtype
        x0 = tensordict.get(self.state_key)
        batch = x0.shape[:-1]
        m_ref = tensordict.get(self.reference_key, None)
        m_ref = torch.zeros(*batch, 1, dtype=dtype) if m_ref is None else m_ref.to(dtype)
        t = tensordict.get(self.time_key)[..., -1].to(dtype)
        prev = tensordict.get(self.plan_key, None)
        has_prev = tensordict.get(self.has_plan_key, None)
        if prev is None or has_prev is None:
            prev = torch.zeros(*batch, self.horizon, dtype=dtype)
            has_prev = torch.zeros(*batch, 1, dtype=torch.bool)
        prev = prev.to(dtype)
        # warm start: the previous plan shifted by one step (its last force repeated)
        shifted = torch.cat([prev[..., 1:], prev[..., -1:]], -1)
        start = torch.where(has_prev, shifted, self.initial_force)
        safe = start[..., 0]
        no_ref = (m_ref.squeeze(-1) <= 0) & (self.cost_terms is None)
        if self.reference_prior is not None:
            m_ref = torch.where(m_ref > 0, m_ref, torch.full_like(m_ref, self.reference_prior))
            no_ref = torch.zeros_like(no_ref)
        velocity = self._horizon_inputs(t)
        weights = None
        if self.uncertainty == "particles":
            weights = self.model.sample_weights(
                self.particles, generator=self.generator, dtype=self.dtype
            )
        ctx = {"x0": x0, "m_ref": m_ref, "velocity": velocity}
        if weights is not None:
            ctx["prep"] = self._prepare(x0, m_ref, velocity, weights)
        # bounds per horizon step: the force bounds, narrowed by the rate limit around the force
        # applied last (a grasp released abruptly is lost before any model can react)
        if self.max_force_change is not None:
            last = torch.where(has_prev, prev[..., :1], self.initial_force)  # [*B, 1]
            steps = torch.arange(1, self.horizon + 1, dtype=dtype)
            lo_h = (last - self.max_force_decrease * steps).clamp_min_(self.f_min)
            hi_h = (last + self.max_force_change * steps).clamp_max_(self.f_max)
        else:
            lo_h = torch.full_like(start, self.f_min)
            hi_h = torch.full_like(start, self.f_max)
        sel = self._knot_sel
        ctx["knot_lo"], ctx["knot_hi"] = lo_h[..., sel], hi_h[..., sel]
        knots0 = start[..., sel]
        optimise = self._cem if self.method == "cem" else self._gradient
        with torch.no_grad():
            knots, cost = optimise(knots0.to(dtype), ctx)
        # one knot: the plan is that force throughout (knots @ interp, without the product)
        if self.knots == 1:
            plan = knots.expand(*batch, self.horizon)
        else:
            plan = knots @ self.interp.to(knots.dtype)
        bad = ~(torch.isfinite(plan).all(-1) & torch.isfinite(cost)) | no_ref
        plan = torch.clamp(torch.where(bad.unsqueeze(-1), start, plan), lo_h, hi_h)
        force = torch.clamp(torch.where(bad, safe, plan[..., 0]), lo_h[..., 0], hi_h[..., 0])
        action = tensordict.get(self.action_key, None)
        if action is None:
            action = torch.zeros(*batch, 7, dtype=x0.dtype)
        action = action.clone()
        action[..., self.force_index] = force.to(action.dtype)
        tensordict.set(self.action_key, action)
        tensordict.set(self.fallback_key, bad.unsqueeze(-1))
        tensordict.set(self.warm_key, has_prev.clone())
        elapsed = torch.full((*batch, 1), time.perf_counter() - started, dtype=torch.float32)
        tensordict.set(self.latency_key, elapsed)  # s, this call
        tensordict.set(self.cost_key, cost.masked_fill(bad, 0.0).unsqueeze(-1).to(x0.dtype))
        # the new plan replaces the carried one; the primer copies it into "next"
        tensordict.set(self.plan_key, plan.to(torch.float32))
        tensordict.set(self.has_plan_key, torch.ones(*batch, 1, dtype=torch.bool))
        return tensordict


def _adam_step(param, grad, moments, step: int, lr: float, betas=(0.9, 0.999), eps=1e-8) -> None:
    """One step of ``torch.optim.Adam`` (its defaults; the single-tensor update it takes on
    CPU), op for op, so the same floats: without the optimizer's per-step bookkeeping, which on
    a decision of K numbers costs more than the update (about 0.15 ms a step)."""
    exp_avg, exp_avg_sq = moments
    beta1, beta2 = betas
    exp_avg.lerp_(grad, 1 - beta1)
    exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
    step_size = lr / (1 - beta1 ** float(step))
    denom = (exp_avg_sq.sqrt() / (1 - beta2 ** float(step)) ** 0.5).add_(eps)
    param.addcdiv_(exp_avg, denom, value=-step_size)


def _interpolation(knots: int, horizon: int) -> tuple[torch.Tensor, list[int]]:
    """Linear interpolation matrix [knots, horizon] from knot values to the horizon's forces,
    knots at evenly spaced steps (the first and the last); one knot = a constant force."""
    if knots == 1:
        return torch.ones(1, horizon, dtype=torch.float64), [0]
    pos = torch.linspace(0, horizon - 1, knots, dtype=torch.float64)
    steps = torch.arange(horizon, dtype=torch.float64)
    interp = (1 - (steps[None, :] - pos[:, None]).abs() / (pos[1] - pos[0])).clamp_min(0.0)
    return interp, [int(round(float(x))) for x in pos]
