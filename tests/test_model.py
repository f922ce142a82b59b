"""FourierGaussianModel: exact-GP equivalence, incremental == batch, calibration, moments."""

from __future__ import annotations

from statistics import NormalDist

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules.planners import CEMPlanner

from torchrl_energy.models import FourierGaussianModel
from torchrl_energy.models.model_env import EnergyModelEnv
from torchrl_energy.motion import NominalMotion
from torchrl_energy.transforms import MassFluctuationCost

KEYS = {
    "state_key": "x",
    "action_key": "u",
    "next_state_key": ("next", "x"),
    "var_key": ("next", "var"),
    "epistemic_key": ("next", "epi"),
    "aleatoric_key": ("next", "ale"),
}


def z_bound(alpha: float, tests: int = 1) -> float:
    """Two-sided standard-normal quantile for a family of ``tests`` checks with total false-alarm
    probability ``alpha`` (Bonferroni); the data are seeded, so a pass is deterministic."""
    return NormalDist().inv_cdf(1 - alpha / (2 * tests))


def pendulum(n: int, seed: int, noise: float = 0.01) -> TensorDict:
    """Damped pendulum, dt = 0.05 s: x = [angle, rate], u = [torque]."""
    g = torch.Generator().manual_seed(seed)
    box = torch.tensor([3.0, 4.0], dtype=torch.float64)
    x = (2 * torch.rand(n, 2, generator=g, dtype=torch.float64) - 1) * box
    u = torch.rand(n, 1, generator=g, dtype=torch.float64) * 4 - 2
    dt = 0.05
    acc = -9.81 * torch.sin(x[:, 0]) - 0.5 * x[:, 1] + u[:, 0]
    xn = x + dt * torch.stack([x[:, 1], acc], -1)
    xn = xn + noise * torch.randn(n, 2, generator=g, dtype=torch.float64)
    return TensorDict({"x": x, "u": u, "next": {"x": xn}}, [n])


def model(m=128, seed=0, dtype=torch.float64):
    return FourierGaussianModel(2, 1, m, seed=seed, dtype=dtype, **KEYS)


@pytest.fixture(scope="module")
def fitted():
    mdl = model(m=256)
    mdl.fit(pendulum(1500, 0), iterations=150)
    return mdl


def test_predictions_equal_the_exact_gp_with_the_feature_kernel():
    mdl = model(m=64)
    data = pendulum(300, 1)
    mdl.fit(data, iterations=30)
    z, y = mdl._data(data)
    zs, ys = mdl._standardise(z, y)
    test = pendulum(50, 2)
    zt, _ = mdl._data(test)
    zts = (zt - mdl.in_mean) / mdl.in_std
    mean, epi, ale = mdl.predict_standardised(zts)
    phi, phit = mdl.features(zs), mdl.features(zts)
    for a in range(2):
        s2 = torch.exp(2 * mdl.log_signal[a])
        n2 = torch.exp(2 * mdl.log_noise[a])
        k = s2 * phi @ phi.T + n2 * torch.eye(len(zs), dtype=torch.float64)
        ks = s2 * phit @ phi.T
        gp_mean = ks @ torch.linalg.solve(k, ys[:, a])
        gp_var = s2 * (phit * phit).sum(-1) - (ks * torch.linalg.solve(k, ks.T).T).sum(-1)
        torch.testing.assert_close(mean[:, a], gp_mean, rtol=0, atol=1e-6)
        torch.testing.assert_close(epi[:, a], gp_var, rtol=0, atol=1e-6)
        torch.testing.assert_close(ale[:, a], n2.expand(50), rtol=0, atol=1e-12)


def test_incremental_update_equals_batch_fit_after_1000_samples():
    data = pendulum(1200, 3)
    inc = model(m=128)
    inc.fit(data[:200], iterations=30)
    inc.update(data[200:700])
    inc.update(data[700:])
    batch = model(m=128)
    batch.load_state_dict(inc.state_dict())
    batch.fit(data, optimize=False, refit_scalers=False)
    test = pendulum(100, 4)
    a = inc.predict(test["x"], test["u"])
    b = batch.predict(test["x"], test["u"])
    for ta, tb in zip(a, b, strict=True):
        torch.testing.assert_close(ta, tb, rtol=0, atol=1e-8)
    torch.testing.assert_close(inc.chol, batch.chol, rtol=0, atol=1e-8)
    torch.testing.assert_close(inc.log_marginal_likelihood(), batch.log_marginal_likelihood())


def test_95_percent_intervals_cover_held_out_targets(fitted):
    test = pendulum(3000, 5)
    mean, epi, ale = fitted.predict(test["x"], test["u"])
    z = (test["next", "x"] - mean) / torch.sqrt(epi + ale)
    # calibrated intervals: each of the 3000 x 2 independent targets falls inside with p = 0.95;
    # the binomial 99.9% interval of the observed fraction (measured: 0.956 and 0.950)
    inside = (z.abs() < 1.96).double()
    for frac, n in [(inside.mean(), inside.numel()), *((c, len(inside)) for c in inside.mean(0))]:
        half = z_bound(1e-3) * (0.95 * 0.05 / n) ** 0.5
        assert abs(frac.item() - 0.95) < half, (frac.item(), n)
    # the fitted noise is the simulated 0.01: the ML estimate from 1500 points has relative sd
    # 1/sqrt(2 * 1500) = 1.8% (measured +2-3%)
    torch.testing.assert_close(ale[0].sqrt(), torch.full((2,), 0.01, dtype=torch.float64),
                               rtol=z_bound(1e-3) / (2 * 1500) ** 0.5, atol=0)  # fmt: skip
    # held-out mean squared error = noise^2 + what the model claims it does not know (mean
    # epistemic variance); the sample RMSE of 3000 residuals per output has relative sd
    # 1/sqrt(2 * 3000) (measured: 0.5% above the claim)
    rmse = (test["next", "x"] - mean).pow(2).mean(0).sqrt()
    claimed = (0.01**2 + epi.mean(0)).sqrt()
    torch.testing.assert_close(rmse, claimed, rtol=z_bound(1e-3, 2) / (2 * 3000) ** 0.5, atol=0)


def test_moment_matching_matches_monte_carlo_over_10_steps(fitted):
    torch.manual_seed(0)
    x0 = torch.tensor([0.4, -0.5], dtype=torch.float64)
    s0 = torch.tensor([[0.02, 0.005], [0.005, 0.05]], dtype=torch.float64)
    us = 0.5 * torch.randn(10, 1, dtype=torch.float64)
    means, covs = fitted.rollout_moments(x0, s0, us)
    n = 100000
    x = x0 + torch.randn(n, 2, dtype=torch.float64) @ torch.linalg.cholesky(s0).T
    for h in range(10):
        mu, epi, ale = fitted.predict(x, us[h].expand(n, 1))
        x = mu + torch.sqrt(epi + ale) * torch.randn_like(mu)
        mc_mean, mc_cov = x.mean(0), torch.cov(x.T)
        assert (means[h] - mc_mean).norm() / mc_mean.norm() < 0.05
        assert (covs[h] - mc_cov).norm() / mc_cov.norm() < 0.05


def test_moment_matching_is_differentiable_in_the_action(fitted):
    u = torch.zeros(10, 1, dtype=torch.float64, requires_grad=True)
    means, covs = fitted.rollout_moments(
        torch.tensor([0.2, 0.0], dtype=torch.float64), 0.01 * torch.eye(2, dtype=torch.float64), u
    )
    (means[-1].sum() + covs[-1].trace()).backward()
    # the gradient is the derivative: central differences (float64, O(eps^2) error) agree
    x0 = torch.tensor([0.2, 0.0], dtype=torch.float64)
    s0 = 0.01 * torch.eye(2, dtype=torch.float64)

    def objective(actions):
        with torch.no_grad():
            m, c = fitted.rollout_moments(x0, s0, actions)
        return (m[-1].sum() + c[-1].trace()).item()

    eps = 1e-5
    g = torch.Generator().manual_seed(1)
    for v in (torch.ones(10, 1, dtype=torch.float64), torch.randn(10, 1, generator=g).double()):
        numeric = (objective(eps * v) - objective(-eps * v)) / (2 * eps)  # directional
        assert abs(numeric) > 1e-3  # the actions matter, so the comparison is not 0 == 0
        torch.testing.assert_close((u.grad * v).sum().item(), numeric, rtol=1e-5, atol=1e-8)


def test_weight_samples_reproduce_the_epistemic_variance(fitted):
    test = pendulum(20, 6)
    g = torch.Generator().manual_seed(0)
    mean, epi, _ = fitted.predict(test["x"], test["u"])
    n, chunk = 16000, 4000  # chunks keep the [P, 20, M] features small
    total = torch.zeros_like(mean)
    square = torch.zeros_like(mean)
    for _ in range(n // chunk):
        w = fitted.sample_weights(chunk, generator=g)
        x, u = test["x"].expand(chunk, 20, 2), test["u"].expand(chunk, 20, 1)
        dev = fitted.predict_with_weights(x, u, w) - mean
        total += dev.sum(0)
        square += (dev * dev).sum(0)
    # the predictions under posterior weights are N(mean, epi) at every one of the 40 outputs:
    # the sample mean is off by < z sqrt(epi / n) and the variance about the known mean, a
    # chi-square(n) / n, by < z sqrt(2 / n) (99.9% over the 40, Bonferroni; measured 2.2 sd
    # and 0.971-1.025)
    z = z_bound(1e-3, 40)
    assert ((total / n).abs() / (epi / n).sqrt()).max() < z
    ratio = square / n / epi
    assert (ratio - 1).abs().max() < z * (2 / n) ** 0.5, ratio


def test_nan_rows_are_rejected_by_count_and_leave_the_posterior_unchanged(fitted):
    before = {k: v.clone() for k, v in fitted.state_dict().items()}
    bad = pendulum(10, 7)
    bad["x"][3, 0] = float("nan")
    bad["next", "x"][8, 1] = float("inf")
    with pytest.raises(ValueError, match=r"2 of 10 transitions .*\[3, 8\]"):
        fitted.update(bad)
    with pytest.raises(ValueError, match="2 of 10"):
        fitted.fit(bad)
    for k, v in fitted.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_state_dict_round_trips_everything(fitted):
    clone = model(m=256, seed=123)  # other frequencies until loaded
    clone.load_state_dict(fitted.state_dict())
    test = pendulum(30, 8)
    for a, b in zip(
        clone.predict(test["x"], test["u"]), fitted.predict(test["x"], test["u"]), strict=True
    ):
        assert torch.equal(a, b)


def test_float32_model_and_tensordict_forward():
    mdl = model(m=64, dtype=torch.float32)
    data = pendulum(200, 9).float()
    mdl.fit(data, iterations=20)
    out = mdl(data[:5].clone())
    assert out["next", "x"].dtype == torch.float32
    assert (out["next", "var"] > 0).all()
    torch.testing.assert_close(out["next", "var"], out["next", "epi"] + out["next", "ale"])


def test_torchrl_cem_planner_runs_on_the_model_env():
    torch.manual_seed(0)
    mdl = FourierGaussianModel(num_features=64, dtype=torch.float32)
    n = 200
    td = TensorDict(
        {
            "energy": {"state": 0.05 * torch.randn(n, 10)},
            "action": 5 * torch.rand(n, 7),
            "next": {"energy": {"state": 0.05 * torch.randn(n, 10)}},
        },
        [n],
    )
    mdl.fit(td, iterations=5)
    env = EnergyModelEnv(mdl, NominalMotion("z_lift"), MassFluctuationCost())
    planner = CEMPlanner(env, planning_horizon=5, optim_steps=2, num_candidates=16, top_k=4)
    state = env.reset()
    state["energy", "mass_reference"] = torch.tensor([0.9])
    assert planner(state)["action"].shape == (1,)
    # a known optimum: without a mass reference only the effort term costs, so the least force
    # (a = -1, F* = F_min) is best; a planner that maximised the cost would pick +1
    cost = MassFluctuationCost(effort_weight=1.0)
    env = EnergyModelEnv(mdl, NominalMotion("z_lift"), cost, force_bounds=(2.0, 15.0))
    planner = CEMPlanner(env, planning_horizon=1, optim_steps=2, num_candidates=16, top_k=4)
    state = env.reset()
    state["energy", "mass_reference"] = torch.tensor([0.0])
    action = planner(state)["action"]
    assert action.item() == -1.0
    assert env.force_from_action(action).item() == 2.0


def test_cholesky_of_a_numerically_singular_gram_gets_the_least_jitter_that_works():
    from torchrl_energy.models.fourier import _safe_cholesky

    g = torch.Generator().manual_seed(0)
    phi = torch.randn(50, 8, generator=g, dtype=torch.float64)
    phi = torch.cat([phi, phi[:, :4] * 3.0], -1)  # 12 features, rank 8
    gram = (phi.T @ phi).expand(2, 12, 12).clone()
    with pytest.raises(torch.linalg.LinAlgError):
        torch.linalg.cholesky(gram)
    chol = _safe_cholesky(gram)
    assert torch.isfinite(chol).all()
    err = (chol @ chol.transpose(-1, -2) - gram).abs().max()
    assert err / gram.diagonal(dim1=-2, dim2=-1).mean() < 1e-5
    pd = gram + torch.eye(12, dtype=torch.float64)  # positive definite: untouched
    assert torch.equal(_safe_cholesky(pd), torch.linalg.cholesky(pd))
    with pytest.raises(torch.linalg.LinAlgError, match="not positive definite"):
        _safe_cholesky(torch.full((3, 3), float("nan"), dtype=torch.float64))


def test_marginal_likelihood_gradient_equals_autograd_through_cholesky():
    # the eigendecomposition's analytic gradient is the derivative of the same function that D
    # Cholesky factors compute (value and gradient to round-off, frequencies included)
    from torchrl_energy.models.fourier import _log_ml, _log_ml_from_stats, _safe_cholesky

    mdl = model(m=32)
    data = pendulum(200, 10)
    mdl.fit(data, iterations=10)
    zs, ys = mdl._standardise(*mdl._data(data))
    g = torch.Generator().manual_seed(0)
    noise = torch.tensor([-2.0, -4.0], dtype=torch.float64)  # lambda_a differ by 40x
    base = [mdl.omega, mdl.log_lengthscale, mdl.log_signal, noise]
    grads = []
    for reference in (False, True):
        params = [(p + 0.1 * torch.randn(p.shape, generator=g.manual_seed(k), dtype=p.dtype))
                  .requires_grad_(True) for k, p in enumerate(base)]  # fmt: skip
        omega, ll, ls, ln = params
        if reference:
            proj = zs @ (omega / torch.exp(ll)).T
            phi = (2.0 / 32) ** 0.5 * torch.cat([torch.cos(proj), torch.sin(proj)], -1)
            lam = torch.exp(2 * (ln - ls))
            chol = _safe_cholesky(phi.T @ phi + lam[:, None, None] * torch.eye(32).double())
            value = _log_ml_from_stats(chol, phi.T @ ys, (ys * ys).sum(0), len(zs), lam, ln)
        else:
            value = _log_ml(zs, ys, omega, ll, ls, ln)
        (value * torch.tensor([1.0, 0.5], dtype=torch.float64)).sum().backward()
        grads.append((value.detach(), [p.grad for p in params]))
    (v, gv), (r, gr) = grads
    torch.testing.assert_close(v, r, rtol=1e-10, atol=0)
    for a, b in zip(gv, gr, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-7 * b.abs().max().item())


def test_orthogonal_and_sobol_frequencies_approximate_the_kernel_better_than_iid():
    # same M, same squared-exponential kernel: the relative Frobenius error of the feature Gram
    # matrix, averaged over 10 draws (measured over 20 draws at d = 17, M = 128: iid
    # 0.195 +- 0.017, orthogonal 0.119 +- 0.010, Sobol 0.142 +- 0.005)
    from torchrl_energy.models.fourier import spectral_points

    d, k = 17, 64
    x = 0.25 * torch.randn(200, d, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    kernel = torch.exp(-0.5 * torch.cdist(x, x) ** 2)

    def error(kind):
        errs = []
        for seed in range(10):
            proj = x @ spectral_points(k, d, seed, kind).T
            phi = torch.cat([proj.cos(), proj.sin()], -1) / k**0.5
            errs.append(((phi @ phi.T - kernel).norm() / kernel.norm()).item())
        return sum(errs) / len(errs)

    iid = error("iid")
    assert error("orthogonal") < 0.75 * iid
    assert error("sobol") < 0.85 * iid
    # every kind draws N(0, I) marginals: an unbiased kernel estimate, the same kernel
    for kind in ("orthogonal", "sobol"):
        w = spectral_points(4096, d, 0, kind)
        assert (w.mean(0).abs() < 4 / 4096**0.5).all(), kind
        assert ((w.var(0) - 1).abs() < 4 * (2 / 4096) ** 0.5).all(), kind


def test_learned_frequencies_raise_the_marginal_likelihood_and_keep_the_feature_map():
    # SSGP: with the frequencies free (same M, same Adam steps), the optimum is at least as likely
    # as with them fixed; the planner's feature map from omega / lengthscale is still the model's
    data = pendulum(400, 11)
    fixed, learned = model(m=16), FourierGaussianModel(2, 1, 16, learn_frequencies=True, **KEYS)
    before = learned.omega.clone()
    ll = [mdl.fit(data, iterations=80)["nll_per_point"] for mdl in (fixed, learned)]
    assert ll[1] < ll[0] - 0.05, ll  # measured: -1.55 -> -2.38 nats per point
    assert not torch.equal(learned.omega, before) and not learned.omega.requires_grad
    zs = learned._inputs(data["x"][:5], data["u"][:5])
    proj = zs @ (learned.omega / torch.exp(learned.log_lengthscale)).T
    phi = (2 / 16) ** 0.5 * torch.cat([proj.cos(), proj.sin()], -1)
    torch.testing.assert_close(learned.features(zs), phi)


def test_calibration_keeps_the_mean_and_is_near_one_for_a_well_specified_model():
    # the pendulum's noise is Gaussian and its inputs i.i.d.: held-out residuals are as large as
    # the in-sample ones, so the cross-validated factor is ~1 (the 95% quantile of 1500 |z| has
    # sd ~3.5%; measured 1.00 and 0.95); the posterior mean is unchanged, the variance scales by
    # the factor squared
    data = pendulum(1500, 12)
    plain, cal = model(m=64), FourierGaussianModel(2, 1, 64, calibration_folds=5, **KEYS)
    for mdl in (plain, cal):
        mdl.fit(data, iterations=60)
    factor = torch.exp(cal.log_calibration)
    assert ((factor - 1).abs() < 0.12).all(), factor
    test = pendulum(50, 13)
    (m0, e0, a0), (m1, e1, a1) = (
        plain.predict(test["x"], test["u"]),
        cal.predict(test["x"], test["u"]),
    )
    torch.testing.assert_close(m1, m0, rtol=0, atol=1e-10)
    torch.testing.assert_close(e1 + a1, (e0 + a0) * factor**2, rtol=1e-8, atol=0)
    # a checkpoint from before the calibration buffer loads as uncalibrated
    old = {k: v for k, v in plain.state_dict().items() if k != "log_calibration"}
    fresh = model(m=64)
    fresh.load_state_dict(old)
    assert torch.equal(fresh.log_calibration, torch.zeros(2, dtype=torch.float64))


def test_residual_variance_is_the_prior_far_from_the_data_and_zero_at_it():
    """Without residual points the basis is overconfident away from the data (variance
    starvation); with them the epistemic variance gains exactly s_a^2 (1 - k^T K^-1 k): 1 x the
    prior far away, nothing at the inducing points, and mean, aleatoric and basis unchanged."""
    from torchrl_energy.models.fourier import _pivoted_cholesky

    data = pendulum(1500, 0)
    plain = model(m=64)
    res = FourierGaussianModel(2, 1, 64, residual_points=48, **KEYS)
    for mdl in (plain, res):
        mdl.fit(data, iterations=40)
    r = len(res.residual_z)
    assert 0 < r <= 48 and res.residual_chol.shape == (r, r)
    # the factor is the inducing points' kernel matrix's own
    u = res.residual_z
    k = torch.exp(-0.5 * torch.cdist(u, u) ** 2)
    torch.testing.assert_close(res.residual_chol @ res.residual_chol.T, k, rtol=0, atol=1e-10)
    at_points = res.residual_variance(u * torch.exp(res.log_lengthscale))
    assert at_points.abs().max() < 1e-10
    zs, _ = res._standardise(*res._data(data))
    inside = res.residual_variance(zs)
    assert (inside >= 0).all() and inside.max() < 0.05  # 48 points cover the box
    test = pendulum(40, 20)
    x = torch.cat([test["x"], torch.tensor([[30.0, 40.0], [-25.0, 60.0]], dtype=torch.float64)])
    u_in = torch.cat([test["u"], torch.zeros(2, 1, dtype=torch.float64)])
    (m0, e0, a0), (m1, e1, a1) = plain.predict(x, u_in), res.predict(x, u_in)
    torch.testing.assert_close(m1, m0, rtol=0, atol=0)
    torch.testing.assert_close(a1, a0, rtol=0, atol=0)
    prior = torch.exp(2 * res.log_signal) * res.out_std**2  # s_a^2 in raw units
    rho = res.residual_variance(res._inputs(x, u_in))
    torch.testing.assert_close(e1 - e0, rho[:, None] * prior, rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(rho[-2:], torch.ones(2, dtype=torch.float64), rtol=0, atol=1e-12)
    assert (e0[-2:] < prior).all()  # the basis alone stays under the prior out there
    # the greedy points are spread: a point set of one repeated input stops at one point
    one, lo = _pivoted_cholesky(torch.zeros(10, 3, dtype=torch.float64), 5)
    assert one.shape == (1, 3) and torch.equal(lo, torch.ones(1, 1, dtype=torch.float64))


def test_moment_matching_with_residual_variance_matches_monte_carlo():
    """The expected residual variance under a Gaussian input is exact (closed form of the
    kernel products), here for an input whose spread reaches well outside the data, and the
    one-step moments with it equal Monte Carlo of the model's own predictive distribution."""
    res = FourierGaussianModel(2, 1, 64, residual_points=32, **KEYS)
    res.fit(pendulum(800, 21), iterations=30)
    x0 = torch.tensor([5.0, 8.0], dtype=torch.float64)  # outside the box [-3, 3] x [-4, 4]
    s0 = torch.tensor([[0.6, 0.2], [0.2, 1.5]], dtype=torch.float64)
    u = torch.tensor([0.7], dtype=torch.float64)
    n = 200000
    g = torch.Generator().manual_seed(0)
    x = x0 + torch.randn(n, 2, generator=g, dtype=torch.float64) @ torch.linalg.cholesky(s0).T
    rho = res.residual_variance(res._inputs(x, u.expand(n, 1)))
    mz = res._inputs(x0, u)
    cov_zs = torch.zeros(3, 3, dtype=torch.float64)
    cov_zs[:2, :2] = s0 / res.in_std[:2, None] / res.in_std[None, :2]
    expected = res._expected_residual(mz, cov_zs)
    assert 0.05 < float(expected) < 0.95  # the check is not 0 == 0 or 1 == 1
    assert abs(float(expected - rho.mean())) < z_bound(1e-3) * float(rho.std()) / n**0.5
    mean, cov = res.moment_match(x0, s0, u)
    mu, epi, ale = res.predict(x, u.expand(n, 1))
    nxt = mu + torch.sqrt(epi + ale) * torch.randn(mu.shape, generator=g, dtype=mu.dtype)
    assert (mean - nxt.mean(0)).norm() / nxt.mean(0).norm() < 0.01
    assert (cov - torch.cov(nxt.T)).norm() / torch.cov(nxt.T).norm() < 0.02


def test_residual_points_round_trip_and_an_older_state_dict_loads_without_them():
    res = FourierGaussianModel(2, 1, 64, residual_points=16, **KEYS)
    res.fit(pendulum(300, 22), iterations=10)
    clone = FourierGaussianModel(2, 1, 64, seed=5, **KEYS)  # no points until loaded
    clone.load_state_dict(res.state_dict())
    test = pendulum(30, 23)
    for a, b in zip(clone.predict(test["x"], test["u"]), res.predict(test["x"], test["u"]),
                    strict=True):  # fmt: skip
        assert torch.equal(a, b)
    old = {k: v for k, v in res.state_dict().items() if not k.startswith("residual")}
    fresh = FourierGaussianModel(2, 1, 64, residual_points=16, **KEYS)
    fresh.load_state_dict(old)
    assert len(fresh.residual_z) == 0  # off until the next fit chooses its points
    with pytest.raises(ValueError, match="residual_points"):
        FourierGaussianModel(2, 1, 64, residual_points=-1)
