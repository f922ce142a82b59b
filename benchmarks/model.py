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
  covariance against 1e5 Monte Carlo rollouts of the same predictive distribution.
* ``exact_gp_rmse_ratio`` (ours / exact GP, test RMSE in standardised units) and
  ``exact_gp_predict_speedup`` (exact GP predict time / ours) for the largest M (``exact_gp_m``;
  every M in ``exact_gp_by_m``), with gpytorch (``pip install -e '.[bench]'``); null when
  gpytorch is not installed.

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

    path = os.path.join(out, f"model_data{'_quick' if quick else ''}.pt")
    if os.path.exists(path):
        return torch.load(path, weights_only=False)
    trials = 4 if quick else 14
    data = collect_energy_trials(0.9, "z_lift", trials=trials, force_range=(5.0, 12.0), seed=1)
    keep = data.select(("energy", "state"), "action", ("next", "energy", "state"))
    torch.save(keep, path)
    return keep


def _split(data, n_train: int):
    return data[:n_train], data[n_train:]


def _rmse_nll(model, test):
    import math

    import torch

    x, u, xn = test["energy", "state"], test["action"], test["next", "energy", "state"]
    mean, epi, ale = model.predict(x, u)
    var = epi + ale
    s = model.out_std
    err = (xn.double() - mean) / s
    rmse = float(err.pow(2).mean().sqrt())
    nll = float((0.5 * ((xn - mean) ** 2 / var + torch.log(2 * math.pi * var / s**2))).mean())
    cover = float((((xn - mean) / var.sqrt()).abs() < 1.96).double().mean())
    return rmse, nll, cover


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
        one = zts[:1].expand(d_out, 1, zts.shape[-1])

        def predict_one():
            p = lik(gp(one))
            return p.mean, p.variance

        predict_s = _timeit(predict_one, 50)
    return {"rmse": rmse, "fit_s": fit_s, "predict_s": predict_s}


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
    sizes = (64, 128, 256) if args.quick else (64, 128, 256, 512)
    iters = 30 if args.quick else 100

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
    model = base
    x0 = test["energy", "state"][5].double()
    s0 = torch.diag(model.out_std**2 * 0.01)
    us = test["action"][5:15].double()
    means, covs = model.rollout_moments(x0, s0, us)
    n_mc = 20000 if args.quick else 100000
    x = x0 + torch.randn(n_mc, 10, dtype=torch.float64) @ torch.linalg.cholesky(s0).T
    mm_err = 0.0
    for h in range(len(us)):
        mu, epi, ale = model.predict(x, us[h].expand(n_mc, -1))
        x = mu + torch.sqrt(epi + ale) * torch.randn_like(mu)
        mc_m, mc_c = x.mean(0), torch.cov(x.T)
        mm_err = max(
            mm_err,
            float((means[h] - mc_m).norm() / mc_m.norm()),
            float((covs[h] - mc_c).norm() / mc_c.norm()),
        )
    print(f"moment matching vs Monte Carlo, 10 steps: largest relative error {mm_err:.4f}")

    gp = None
    try:
        import gpytorch  # noqa: F401

        gp = _exact_gp(train, test, base, 20 if args.quick else 50)
        print(f"exact GP (gpytorch): {gp}")
    except ImportError:
        print("gpytorch not installed (pip install -e '.[bench]'): exact GP comparison skipped")
    ours = accuracy[256] if 256 in accuracy else accuracy[sizes[-1]]
    by_m = (
        {
            m: {
                "rmse_ratio": round(accuracy[m]["rmse"] / gp["rmse"], 3),
                "predict_speedup": round(gp["predict_s"] / (predict_us[m] * 1e-6), 1),
            }
            for m in sizes
        }
        if gp
        else None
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
        "exact_gp_rmse_ratio": by_m[top]["rmse_ratio"] if gp else None,
        "exact_gp_predict_speedup": by_m[top]["predict_speedup"] if gp else None,
        "exact_gp_m": top,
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
