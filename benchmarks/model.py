"""World-model benchmark: cost per update and per prediction vs M and N, calibration, moment
matching vs Monte Carlo, and the Fourier model against an exact GP on the same simulated data.

Data: energy-state transitions from simulated trials (0.9 kg, Z-lift, piecewise-constant random
F*, the learning loop's exploration), split by trial into train (N = 2500, about ten 25 s trials)
and test. One thread.

* ``update_us`` / ``predict_us``: per-sample ``update`` time and per-query (B = 1, mean and
  variance) ``predict`` time, by M, medians over repeats; ``*_vs_n`` the same at M = 256 for models
  holding N = 1e2 .. 1e5 samples (flat: the cost does not grow with the data).
* ``coverage95``: fraction of test targets inside the 95% predictive interval (M = 256).
* ``mm_vs_mc_rel_err``: largest relative error (norm) of the 10-step moment-matched mean and
  covariance against 1e5 Monte Carlo rollouts of the same predictive distribution (M = 256),
  ``*_by_step`` at each step (step 1 is exact up to Monte Carlo noise: what grows after it is
  the Gaussian closure); ``default_mm_vs_mc_rel_err`` the same for the recipes' model (its M
  and spectral construction), ``*_basis`` that model without its residual points.
* ``exact_gp_rmse_ratio`` (ours / exact GP, test RMSE in standardised units) and
  ``exact_gp_predict_speedup`` (exact GP predict time / ours, B = 1, timed in back-to-back
  pairs, the median ratio) for the largest M (``exact_gp_m``;
  every M in ``exact_gp_by_m``); ``default_rmse_ratio`` / ``default_predict_speedup`` the same
  at the recipes' M (recipes/model/fourier.yaml; the RMSE ratio and ``default_coverage95`` of
  its spectral construction, ``default_variant``), the ratio averaged over ``seeds`` frequency
  draws: one test split of four trials makes a single draw's RMSE vary by +-15% (measured, iid
  M = 128: 0.64 .. 0.94), more than the differences between M = 128 and 512. The exact GP is
  gpytorch's (``pip install -e '.[bench]'``) or, without it, a float64 Cholesky GP (ARD RBF per
  output, hyperparameters by marginal likelihood on a subset, ``exact_gp["impl"]``).
* ``variants``: at the recipes' M, each spectral construction (iid, orthogonal, Sobol), learned
  frequencies (SSGP), cross-validated variance calibration and the residual variance of 128
  inducing points (``residual_points``): test RMSE (mean and sd over seeds), ratio to the exact
  GP, 95% coverage on all test transitions, on the valid ones (``coverage95_valid``: contact in
  x and x_next) and per test trial (``coverage95_by_trial``); ``exact_gp`` has the exact GP's
  coverage on the same split.

    python benchmarks/model.py [--quick] [--out benchmarks/out]

The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _timeit(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def _data(out: str, quick: bool):
    import torch

    from envs.shadow_hand.trials import collect_energy_trials

    path = os.path.join(out, f"model_data_v2{'_quick' if quick else ''}.pt")
    if os.path.exists(path):
        return torch.load(path, weights_only=False)
    trials = 4 if quick else 14
    data = collect_energy_trials(0.9, "z_lift", trials=trials, force_range=(5.0, 12.0), seed=1)
    keep = data.select(
        ("energy", "state"), "action", ("next", "energy", "state"),
        ("energy", "valid"), ("next", "energy", "valid"),
    )  # fmt: skip
    torch.save(keep, path)
    return keep


def _split(data, n_train: int):
    return data[:n_train], data[n_train:]


def _rmse_nll(model, test, detail: bool = False):
    import math

    import torch

    x, u, xn = test["energy", "state"], test["action"], test["next", "energy", "state"]
    mean, epi, ale = model.predict(x, u)
    var = epi + ale
    s = model.out_std
    err = (xn.double() - mean) / s
    rmse = float(err.pow(2).mean().sqrt())
    nll = float((0.5 * ((xn - mean) ** 2 / var + torch.log(2 * math.pi * var / s**2))).mean())
    inside = (((xn - mean) / var.sqrt()).abs() < _Z95).double()
    if not detail:
        return rmse, nll, float(inside.mean())
    valid = (test["energy", "valid"] & test["next", "energy", "valid"]).squeeze(-1)
    trial = TRIAL_STEPS
    by_trial = [round(float(inside[k : k + trial].mean()), 3) for k in range(0, len(xn), trial)]
    return {
        "rmse": rmse,
        "coverage95": float(inside.mean()),
        "coverage95_valid": float(inside[valid].mean()),
        "coverage95_by_trial": by_trial,
    }


def _exact_gp_torch(train, test, model, iterations: int, subset: int):
    """Batch of independent exact GPs (ARD RBF per output, constant mean), float64 Cholesky, on
    the model's standardisation: hyperparameters by Adam on the exact marginal likelihood of a
    random ``subset`` of the training data (cubic cost), started from the Fourier model's, then
    the posterior on all of it."""
    import math

    import torch

    zs, ys = model._standardise(*model._data(train))
    zts, yts = model._standardise(*model._data(test))
    d_out, n = ys.shape[-1], len(zs)

    def kern(a, b, ll, ls):
        a, b = a / torch.exp(ll)[:, None, :], b / torch.exp(ll)[:, None, :]
        d2 = (a * a).sum(-1)[..., :, None] + (b * b).sum(-1)[..., None, :] - 2 * a @ b.mT
        return torch.exp(2 * ls)[:, None, None] * torch.exp(-0.5 * d2.clamp_min(0))

    def chol(x, ll, ls, ln):
        k = kern(x.expand(d_out, *x.shape), x.expand(d_out, *x.shape), ll, ls)
        return torch.linalg.cholesky(k + torch.exp(2 * ln)[:, None, None] * torch.eye(len(x)))

    ll = model.log_lengthscale.double().expand(d_out, -1).clone().requires_grad_(True)
    ls = model.log_signal.double().clone().requires_grad_(True)
    ln = model.log_noise.double().clone().requires_grad_(True)
    mu = torch.zeros(d_out, dtype=torch.float64, requires_grad=True)
    idx = torch.randperm(n, generator=torch.Generator().manual_seed(0))[: min(subset, n)]
    opt = torch.optim.Adam([ll, ls, ln, mu], lr=0.05)
    t0 = time.perf_counter()
    for _ in range(iterations):
        opt.zero_grad()
        lo = chol(zs[idx], ll, ls, ln)
        a = torch.linalg.solve_triangular(lo, (ys[idx].T - mu[:, None])[..., None], upper=False)
        loss = (0.5 * a.pow(2).sum((-1, -2)) + lo.diagonal(dim1=-2, dim2=-1).log().sum(-1)).sum()
        (loss / len(idx)).backward()
        opt.step()
        with torch.no_grad():
            ln.clamp_(min=math.log(1e-3))
    with torch.no_grad():
        lo = chol(zs, ll, ls, ln)
        alpha = torch.cholesky_solve((ys.T - mu[:, None])[..., None], lo)
        fit_s = time.perf_counter() - t0

        def predict(q):
            ks = kern(q.expand(d_out, *q.shape), zs.expand(d_out, *zs.shape), ll, ls)
            v = torch.linalg.solve_triangular(lo, ks.mT, upper=False)
            return (ks @ alpha).squeeze(-1).T + mu, torch.exp(2 * ls) - v.pow(2).sum(-2).T

        mean, var = predict(zts)
        rmse = float((mean - yts).pow(2).mean().sqrt())
        sd = (var + torch.exp(2 * ln)).sqrt()
        inside = ((yts - mean).abs() < _Z95 * sd).double()
        coverage = [round(float(inside[k : k + TRIAL_STEPS].mean()), 3)
                    for k in range(0, len(inside), TRIAL_STEPS)]  # fmt: skip
        one = zts[:1]
        predict_s = _timeit(lambda: predict(one), 50)
    return {"rmse": rmse, "fit_s": fit_s, "predict_s": predict_s, "impl": "torch_cholesky",
            "coverage95": round(float(inside.mean()), 3), "coverage95_by_trial": coverage,
            "subset": len(idx), "iterations": iterations,
            "predict": lambda: predict(one)}  # fmt: skip


def _exact_gp(train, test, model, iterations: int):
    """Batch of independent exact GPs (ARD RBF), gpytorch, on the model's standardisation."""
    import gpytorch
    import torch

    z, y = model._data(train)
    zs, ys = model._standardise(z, y)
    zt, yt = model._data(test)
    zts, yts = model._standardise(zt, yt)
    d_out = ys.shape[-1]
    zs, ys, zts = zs.float(), ys.float(), zts.float()
    batch = torch.Size([d_out])

    class GP(gpytorch.models.ExactGP):
        def __init__(self, x, y, lik):
            super().__init__(x, y, lik)
            self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
            self.covar_module = gpytorch.kernels.ScaleKernel(
                gpytorch.kernels.RBFKernel(ard_num_dims=x.shape[-1], batch_shape=batch),
                batch_shape=batch,
            )

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(
                self.mean_module(x), self.covar_module(x)
            )

    lik = gpytorch.likelihoods.GaussianLikelihood(batch_shape=batch)
    xb, yb = zs.expand(d_out, *zs.shape), ys.T.contiguous()
    gp = GP(xb, yb, lik)
    gp.train()
    lik.train()
    opt = torch.optim.Adam(gp.parameters(), lr=0.1)
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, gp)
    t0 = time.perf_counter()
    for _ in range(iterations):
        opt.zero_grad()
        loss = -mll(gp(xb), yb).sum()
        loss.backward()
        opt.step()
    fit_s = time.perf_counter() - t0
    gp.eval()
    lik.eval()
    with torch.no_grad(), gpytorch.settings.fast_pred_var():
        pred = lik(gp(zts.expand(d_out, *zts.shape)))
        mean = pred.mean.T
        rmse = float((mean.double() - yts).pow(2).mean().sqrt())
        inside = ((yts - mean.double()).abs() < _Z95 * pred.variance.T.double().sqrt()).double()
        coverage = [round(float(inside[k : k + TRIAL_STEPS].mean()), 3)
                    for k in range(0, len(inside), TRIAL_STEPS)]  # fmt: skip
        one = zts[:1].expand(d_out, 1, zts.shape[-1])

        def predict_one():
            p = lik(gp(one))
            return p.mean, p.variance

        predict_s = _timeit(predict_one, 50)

    def predict_no_grad():
        with torch.no_grad(), gpytorch.settings.fast_pred_var():
            return predict_one()

    return {"rmse": rmse, "fit_s": fit_s, "predict_s": predict_s, "impl": "gpytorch",
            "coverage95": round(float(inside.mean()), 3), "coverage95_by_trial": coverage,
            "predict": predict_no_grad}  # fmt: skip


TRIAL_STEPS = 250  # 25 s trials at 10 Hz, none ended early (no grasp was lost)
_Z95 = 1.959963984540054  # the 95% interval's half-width in standard deviations
VARIANTS = {
    "iid": {},
    "orthogonal": {"spectral": "orthogonal"},
    "sobol": {"spectral": "sobol"},
    "ssgp": {"learn_frequencies": True},
    "ssgp_orthogonal": {"learn_frequencies": True, "spectral": "orthogonal"},
    "ssgp_calibrated": {"learn_frequencies": True, "calibration_folds": 5},
    "iid_calibrated": {"calibration_folds": 5},
    "iid_residual": {"residual_points": 128},
    "ssgp_residual": {"learn_frequencies": True, "residual_points": 128},
}


def _recipe() -> dict:
    import yaml

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with open(os.path.join(root, "recipes", "model", "fourier.yaml")) as fh:
        return yaml.safe_load(fh)


def _recipe_m() -> int:
    return int(_recipe()["num_features"])


def _recipe_variant() -> str:
    """The name in ``VARIANTS`` of the recipes' model (spectral points, SSGP, calibration)."""
    rec = _recipe()
    want = {"spectral": rec.get("spectral", "iid"),
            "learn_frequencies": bool(rec.get("learn_frequencies", False)),
            "calibration_folds": int(rec.get("calibration_folds", 0)),
            "residual_points": int(rec.get("residual_points", 0))}  # fmt: skip
    base = {"spectral": "iid", "learn_frequencies": False, "calibration_folds": 0,
            "residual_points": 0}  # fmt: skip
    for name, opts in VARIANTS.items():
        if {**base, **opts} == want:
            return name
    raise ValueError(f"recipes/model/fourier.yaml: no benchmark variant builds {want}")


def _paired_speedup(slow, fast, repeats: int) -> float:
    """Median over ``repeats`` of (time of ``slow`` / time of ``fast``), each pair timed back to
    back: a ratio that a machine's load, which changes from minute to minute, mostly cancels."""
    ratios = [_timeit(slow, 20) / _timeit(fast, 100) for _ in range(repeats)]
    return round(statistics.median(ratios), 1)


def _mm_vs_mc(model, test, n_mc: int, steps: int = 10) -> list[float]:
    """Relative error (norm; the larger of mean's and covariance's) of the moment-matched state
    against ``n_mc`` Monte Carlo rollouts of the same predictive distribution, at each of
    ``steps`` steps from a test state. Step 1 has exact input moments, so its error is the Monte
    Carlo's own; later steps add the Gaussian closure's (the propagated distribution is not
    Gaussian, moment matching treats it as one)."""
    import torch

    gen = torch.Generator().manual_seed(0)
    x0 = test["energy", "state"][5].double()
    s0 = torch.diag(model.out_std**2 * 0.01)
    us = test["action"][5 : 5 + steps].double()
    means, covs = model.rollout_moments(x0, s0, us)
    x = x0 + torch.randn(n_mc, x0.shape[-1], generator=gen, dtype=torch.float64) @ (
        torch.linalg.cholesky(s0).T
    )
    errors = []
    for h in range(len(us)):
        mu, epi, ale = model.predict(x, us[h].expand(n_mc, -1))
        x = mu + torch.sqrt(epi + ale) * torch.randn(mu.shape, generator=gen, dtype=mu.dtype)
        mc_m, mc_c = x.mean(0), torch.cov(x.T)
        errors.append(round(max(float((means[h] - mc_m).norm() / mc_m.norm()),
                                float((covs[h] - mc_c).norm() / mc_c.norm())), 4))  # fmt: skip
    return errors


def _variants(train, test, m: int, seeds, iters: int) -> dict:
    from torchrl_energy.models import FourierGaussianModel

    out = {}
    for name, kw in VARIANTS.items():
        rows = []
        for seed in seeds:
            model = FourierGaussianModel(num_features=m, seed=seed, **kw)
            t0 = time.perf_counter()
            model.fit(train, iterations=iters)
            fit_s = time.perf_counter() - t0
            rows.append({**_rmse_nll(model, test, detail=True), "fit_s": fit_s})
        rmse = [r["rmse"] for r in rows]
        mean = statistics.fmean(rmse)
        out[name] = {
            "rmse": round(mean, 4),
            "rmse_sd": round(statistics.stdev(rmse), 4) if len(rmse) > 1 else 0.0,
            "rmse_by_seed": [round(v, 3) for v in rmse],
            **{k: round(statistics.fmean(r[k] for r in rows), 3)
               for k in ("coverage95", "coverage95_valid", "fit_s")},
            "coverage95_by_trial": [round(statistics.fmean(c), 3) for c in
                                    zip(*(r["coverage95_by_trial"] for r in rows), strict=True)],
        }  # fmt: skip
        print(f"M={m} {name}: {out[name]}")
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="less data, fewer sizes")
    parser.add_argument("--out", default="benchmarks/out")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)

    import torch

    from torchrl_energy.models import FourierGaussianModel

    torch.set_num_threads(1)
    start = time.time()
    data = _data(args.out, args.quick)
    n_train = min(2500, int(0.8 * len(data)))
    train, test = _split(data, n_train)
    default_m = _recipe_m()
    sizes = (64, 128, 256) if args.quick else (64, 128, 256, 512)
    sizes = tuple(sorted({*sizes, default_m}))
    iters = 30 if args.quick else 100
    seeds = (0, 1) if args.quick else (0, 1, 2, 3, 4)

    x1, u1 = test["energy", "state"][:1], test["action"][:1]  # one query
    update_us, predict_us, accuracy = {}, {}, {}
    models = {}
    for m in sizes:
        model = FourierGaussianModel(num_features=m, seed=0)
        model.fit(train, iterations=iters)
        models[m] = model
        rmse, nll, cover = _rmse_nll(model, test)
        accuracy[m] = {"rmse": round(rmse, 4), "nll": round(nll, 3), "coverage95": round(cover, 3)}
        chunk = train[:100]
        probe = FourierGaussianModel(num_features=m, seed=0)
        probe.load_state_dict(model.state_dict())
        update_us[m] = round(_timeit(lambda p=probe, c=chunk: p.update(c), 3) / 100 * 1e6, 1)
        predict_us[m] = round(_timeit(lambda mo=model: mo.predict(x1, u1), 200) * 1e6, 1)
        print(f"M={m}: update {update_us[m]} us/sample, predict {predict_us[m]} us, {accuracy[m]}")

    # cost vs N at M = 256: models holding N samples (replicated data, no refit of hyperparameters)
    base = models[256] if 256 in models else models[sizes[-1]]
    ns = (100, 1000, 10000) if args.quick else (100, 1000, 10000, 100000)
    update_vs_n, predict_vs_n = {}, {}
    for n in ns:
        rep = torch.cat([train] * (n // len(train) + 1), 0)[:n]
        model = FourierGaussianModel(num_features=base.num_features, seed=0)
        model.load_state_dict(base.state_dict())
        model.fit(rep, optimize=False, refit_scalers=False)
        chunk = train[:100]
        update_vs_n[n] = round(_timeit(lambda mo=model, c=chunk: mo.update(c), 3) / 100 * 1e6, 1)
        predict_vs_n[n] = round(_timeit(lambda mo=model: mo.predict(x1, u1), 200) * 1e6, 1)
        print(f"N={n}: update {update_vs_n[n]} us/sample, predict {predict_vs_n[n]} us")

    # moment matching vs Monte Carlo over 10 steps on the energy model
    n_mc = 20000 if args.quick else 100000
    mm_steps = _mm_vs_mc(base, test, n_mc)
    mm_err = max(mm_steps)
    # the recipes' own model (its M and spectral construction, frequency seed 0)
    variant = _recipe_variant()
    if not VARIANTS[variant] and default_m in models:  # iid: the model of that M fitted above
        recipe_model = models[default_m]
    else:
        recipe_model = FourierGaussianModel(num_features=default_m, seed=0, **VARIANTS[variant])
        recipe_model.fit(train, iterations=iters)
    mm_default = _mm_vs_mc(recipe_model, test, n_mc)
    mm_basis = None  # the same model without its residual points: what they change
    if getattr(recipe_model, "residual_points", 0):
        basis = FourierGaussianModel(num_features=default_m, seed=0)
        basis.load_state_dict({k: v for k, v in recipe_model.state_dict().items()
                               if not k.startswith("residual")})  # fmt: skip
        mm_basis = _mm_vs_mc(basis, test, n_mc)
    print(f"moment matching vs Monte Carlo, 10 steps: largest relative error {mm_err:.4f} "
          f"(by step {mm_steps}); the recipes' model (M = {default_m}, {variant}): "
          f"{max(mm_default):.4f}")  # fmt: skip

    variants = _variants(train, test, default_m, seeds, iters)

    try:
        import gpytorch  # noqa: F401

        gp = _exact_gp(train, test, base, 20 if args.quick else 50)
    except ImportError:  # the same reference without gpytorch
        budget = (15, 300) if args.quick else (60, 1000)  # Adam steps, subset size
        gp = _exact_gp_torch(train, test, models[sizes[-1]], *budget)
    print(f"exact GP: {gp}")
    for v in variants.values():
        v["rmse_ratio"] = round(v["rmse"] / gp["rmse"], 3)
    ours = accuracy[256] if 256 in accuracy else accuracy[sizes[-1]]
    gp_predict = gp.pop("predict")
    by_m = {
        m: {
            "rmse_ratio": round(accuracy[m]["rmse"] / gp["rmse"], 3),
            "predict_speedup": _paired_speedup(
                gp_predict, lambda mo=models[m]: mo.predict(x1, u1), 3 if args.quick else 7
            ),
        }
        for m in sizes
    }
    if recipe_model is models.get(default_m):  # timed above
        recipe_speedup = by_m[default_m]["predict_speedup"]
    else:
        recipe_speedup = _paired_speedup(
            gp_predict, lambda: recipe_model.predict(x1, u1), 3 if args.quick else 7
        )
    top = sizes[-1]  # the headline comparison: the largest model
    summary = {
        "update_us": update_us,
        "predict_us": predict_us,
        "update_us_vs_n": update_vs_n,
        "predict_us_vs_n": predict_vs_n,
        "accuracy": accuracy,
        "coverage95": ours["coverage95"],
        "mm_vs_mc_rel_err": round(mm_err, 4),
        "mm_vs_mc_rel_err_by_step": mm_steps,
        "default_mm_vs_mc_rel_err": max(mm_default),
        "default_mm_vs_mc_rel_err_by_step": mm_default,
        "default_mm_vs_mc_rel_err_basis": max(mm_basis) if mm_basis else None,
        "exact_gp_rmse_ratio": by_m[top]["rmse_ratio"],
        "exact_gp_predict_speedup": by_m[top]["predict_speedup"],
        "exact_gp_m": top,
        "default_m": default_m,
        "default_variant": variant,
        "default_rmse_ratio": variants[variant]["rmse_ratio"],
        "default_rmse_ratio_seed0": round(_rmse_nll(recipe_model, test)[0] / gp["rmse"], 3),
        "default_predict_speedup": recipe_speedup,
        "default_coverage95": variants[variant]["coverage95"],
        "seeds": list(seeds),
        "variants": variants,
        "exact_gp_by_m": by_m,
        "exact_gp": gp,
        "n_train": n_train,
        "n_test": len(test),
        "wall_s": round(time.time() - start, 1),
    }
    with open(os.path.join(args.out, "model.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
