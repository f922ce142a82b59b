"""Fourier-featured linear Gaussian world model (Bayesian linear regression on random Fourier
features, a sparse-spectrum GP) for x_{t+1} = x_t + f(x_t, u_t) + eps.

Model. Inputs z = [x, u] (d = state + action dims) and targets y = x_{t+1} - x_t (D outputs) are
standardised with scalers set at the last ``fit``. M features (M/2 frequencies, cos/sin pairs)
are shared by all outputs,

    phi(z) = sqrt(2 / M) [cos(Omega z / l), sin(Omega z / l)],   Omega ~ N(0, I) drawn once (seed),

so phi(z)^T phi(z') approximates exp(-|z - z'|^2_l / 2) (squared-exponential, lengthscales l per
input). Output a has weights w_a ~ N(0, s_a^2 I) and noise N(0, sigma_a^2). With
A_a = Phi^T Phi + lambda_a I (lambda_a = sigma_a^2 / s_a^2) the posterior is
w_a ~ N(A_a^-1 Phi^T y_a, sigma_a^2 A_a^-1); this equals an exact GP with kernel
s_a^2 phi(z)^T phi(z') (tested to 1e-6).

Learning. ``fit(td)`` rebuilds everything from data (scalers, optionally hyperparameters by
maximising the exact log marginal likelihood with Adam, one eigendecomposition of Phi^T Phi per
step with an analytic gradient, then the Cholesky factors L_a of A_a);
``update(td)`` folds in new samples with exact rank-one Cholesky updates, O(D M^2) per sample
whatever the data size (equal to a batch fit with the same scalers and hyperparameters, 1e-8 in
float64). Schedule used by the learning loop: ``fit`` with hyperparameter optimisation after each
trial, on all data so far.

Prediction. Deterministic inputs: mean, epistemic variance sigma_a^2 phi^T A_a^-1 phi and aleatoric
variance sigma_a^2 (the variance uses one eigendecomposition of Phi^T Phi shared by all outputs,
exact because the outputs share features, rebuilt lazily after updates). Gaussian inputs: exact
moment matching of the features (mean, full output covariance, input-output covariance), chained
over a horizon in the delta formulation. Posterior weight samples for particle rollouts. All
batched over leading dims and differentiable; float32 or float64 (``dtype``).

Away from the data. A finite feature basis is overconfident where it extrapolates (variance
starvation: the data pin the M weights, and far from the data the features are still those
weights' combinations, so the epistemic variance does not return to the prior's s_a^2 as an
exact GP's does). ``residual_points`` > 0 adds back the prior variance that R inducing points,
chosen from the fitted inputs by pivoted Cholesky, do not explain (FITC's correction),

    epistemic_a(z) = sigma_a^2 phi^T A_a^-1 phi + s_a^2 (1 - k_R(z)^T K_RR^-1 k_R(z)),

with k the unit squared-exponential kernel of the model's lengthscales: ~0 at the data, s_a^2 far
from it. It is independent from input to input (not a function of the weights): predictions,
moment matching and ``EnergyModelEnv`` include it, weight samples (particle rollouts) do not, so
the particle planner's plans are unchanged by it. The points are chosen at each ``fit`` and kept
by ``update``.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch.linalg import solve_triangular

__all__ = ["FourierGaussianModel", "spectral_points"]

SPECTRAL = ("iid", "orthogonal", "sobol")
_Z95 = 1.959963984540054  # standard-normal 97.5% quantile: the 95% interval's half-width


def spectral_points(k: int, d: int, seed: int = 0, kind: str = "iid") -> torch.Tensor:
    """k frequencies in R^d whose cos/sin features approximate the unit squared-exponential
    kernel, float64 ``[k, d]``; every kind has N(0, I) marginals (an unbiased kernel estimate).

    * ``iid``: independent N(0, I) rows (Rahimi and Recht 2007); the kernel error is O(1/sqrt(k)).
    * ``orthogonal``: blocks of d exactly orthogonal directions (QR of a Gaussian matrix, signs
      fixed so the directions are Haar-distributed) scaled by chi_d-distributed norms (Yu et al.
      2016): no two frequencies of a block are nearly parallel, so the error is smaller at the
      same k.
    * ``sobol``: a scrambled Sobol sequence mapped through the Gaussian inverse CDF (quasi-Monte
      Carlo): the points fill the spectrum more evenly than random ones.
    """
    g = torch.Generator().manual_seed(seed)
    if kind == "iid":
        return torch.randn(k, d, generator=g, dtype=torch.float64)
    if kind == "orthogonal":
        blocks = []
        for _ in range(-(-k // d)):
            q, r = torch.linalg.qr(torch.randn(d, d, generator=g, dtype=torch.float64))
            q = q * torch.sign(torch.diagonal(r))  # columns: Haar-distributed orthonormal
            norms = torch.randn(d, d, generator=g, dtype=torch.float64).norm(dim=-1)  # chi_d
            blocks.append(norms[:, None] * q.T)
        return torch.cat(blocks)[:k]
    if kind == "sobol":
        engine = torch.quasirandom.SobolEngine(d, scramble=True, seed=seed)
        u = engine.draw(k, dtype=torch.float64).clamp(1e-12, 1 - 1e-12)
        return math.sqrt(2.0) * torch.erfinv(2 * u - 1)
    raise ValueError(f"spectral must be one of {SPECTRAL}, got {kind!r}")


class FourierGaussianModel(TensorDictModuleBase):
    """TensorDict module: (state, action) -> next-state mean and variance.

    Args:
        state_dim, action_dim: D and the action size (d = D + action_dim).
        num_features: M (even).
        seed: draws the frequencies.
        dtype: computation dtype (float64 recommended for the incremental updates).
        state_key, action_key: inputs; ``next_state_key``: training target and output mean;
        ``var_key`` / ``epistemic_key`` / ``aleatoric_key``: output variances (diagonal).
        lengthscale, signal_std, noise_std: initial hyperparameters (standardised units).
        spectral: how the frequencies are drawn (``spectral_points``: iid, orthogonal, sobol);
            all approximate the same kernel.
        learn_frequencies: also fit the frequencies by the marginal likelihood (sparse-spectrum
            GP, Lazaro-Gredilla et al. 2010), with their N(0, I) prior times ``frequency_prior``
            as a penalty (MAP) against overfitting; ``omega`` stays [M/2, d] with the same
            meaning, each refit starts from the last one's frequencies.
        calibration_folds: > 1 scales each output's predictive spread after a hyperparameter fit
            so that blocked cross-validation residuals have 95% coverage (``_calibration``); the
            factor is folded into ``log_noise`` and ``log_signal`` (``log_calibration``).
        residual_points: R > 0 adds the prior variance that R inducing points do not explain to
            the epistemic variance (module docstring, "Away from the data"); 0: the basis alone.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.models import FourierGaussianModel
        >>> g = torch.Generator().manual_seed(0)
        >>> x = torch.rand(64, 10, generator=g, dtype=torch.float64)  # energy states
        >>> u = torch.rand(64, 7, generator=g, dtype=torch.float64)  # [v_C, omega_C, F*]
        >>> x_next = x + 0.1 * u[:, 6:]  # every state entry grows with the force
        >>> data = TensorDict(
        ...     energy={"state": x}, action=u, next={"energy": {"state": x_next}}, batch_size=[64]
        ... )
        >>> model = FourierGaussianModel(state_dim=10, action_dim=7, num_features=32, seed=0)
        >>> model.fit(data, iterations=10)["points"]  # hyperparameters by marginal likelihood
        64
        >>> out = model(data[:5].exclude("next"))  # writes the next-state mean and variances
        >>> out["next", "energy", "state"].shape, out["next", "energy", "state_var"].shape
        (torch.Size([5, 10]), torch.Size([5, 10]))
        >>> mean, epistemic, aleatoric = model.predict(x[:5], u[:5])
        >>> bool((mean - x_next[:5]).abs().max() < 0.05), bool((epistemic > 0).all())
        (True, True)
        >>> model.sample_weights(4).shape  # posterior weight samples (particles): [P, D, M]
        torch.Size([4, 10, 32])
    """

    def __init__(
        self,
        state_dim: int = 10,
        action_dim: int = 7,
        num_features: int = 256,
        seed: int = 0,
        dtype: torch.dtype = torch.float64,
        state_key: NestedKey = ("energy", "state"),
        action_key: NestedKey = "action",
        next_state_key: NestedKey = ("next", "energy", "state"),
        var_key: NestedKey = ("next", "energy", "state_var"),
        epistemic_key: NestedKey = ("next", "energy", "state_var_epistemic"),
        aleatoric_key: NestedKey = ("next", "energy", "state_var_aleatoric"),
        lengthscale: float = 1.0,
        signal_std: float = 1.0,
        noise_std: float = 0.1,
        spectral: str = "iid",
        learn_frequencies: bool = False,
        frequency_prior: float = 1.0,
        calibration_folds: int = 0,
        residual_points: int = 0,
    ):
        super().__init__()
        if num_features < 2 or num_features % 2:
            raise ValueError(f"model.num_features must be an even number >= 2, got {num_features}")
        self.state_dim, self.action_dim = state_dim, action_dim
        self.in_dim = state_dim + action_dim
        self.num_features = num_features
        self.dtype = dtype
        self.state_key, self.action_key, self.next_state_key = state_key, action_key, next_state_key
        self.var_key, self.epistemic_key, self.aleatoric_key = var_key, epistemic_key, aleatoric_key
        self.in_keys = [state_key, action_key]
        self.out_keys = [next_state_key, var_key, epistemic_key, aleatoric_key]
        k, d, out = num_features // 2, self.in_dim, state_dim
        kw = {"dtype": dtype}
        if spectral not in SPECTRAL:
            raise ValueError(f"model.spectral must be one of {SPECTRAL}, got {spectral!r}")
        self.spectral = spectral
        self.learn_frequencies, self.frequency_prior = learn_frequencies, frequency_prior
        self.calibration_folds = calibration_folds
        if residual_points < 0:
            raise ValueError(f"model.residual_points must be >= 0, got {residual_points}")
        self.residual_points = residual_points
        self.register_buffer("omega", spectral_points(k, d, seed, spectral).to(dtype))
        self.register_buffer("log_lengthscale", torch.full((d,), math.log(lengthscale), **kw))
        self.register_buffer("log_signal", torch.full((out,), math.log(signal_std), **kw))
        self.register_buffer("log_noise", torch.full((out,), math.log(noise_std), **kw))
        # log c_a included in log_noise and log_signal (see ``_calibration``); 0 = uncalibrated
        self.register_buffer("log_calibration", torch.zeros(out, **kw))
        self.register_buffer("in_mean", torch.zeros(d, **kw))
        self.register_buffer("in_std", torch.ones(d, **kw))
        self.register_buffer("out_mean", torch.zeros(out, **kw))
        self.register_buffer("out_std", torch.ones(out, **kw))
        self.register_buffer("chol", self._prior_chol())  # [D, M, M]
        self.register_buffer("b", torch.zeros(num_features, out, **kw))  # Phi^T Y
        self.register_buffer("yy", torch.zeros(out, **kw))  # sum y^2
        self.register_buffer("count", torch.zeros((), dtype=torch.long))
        # range of the states seen in the data (planners keep imagined states inside it)
        self.register_buffer("state_min", torch.full((out,), -math.inf, **kw))
        self.register_buffer("state_max", torch.full((out,), math.inf, **kw))
        # inducing points of the residual variance (standardised inputs / lengthscales) and the
        # Cholesky factor of their unit kernel matrix; R = 0 until a fit chooses them
        self.register_buffer("residual_z", torch.zeros(0, d, **kw))
        self.register_buffer("residual_chol", torch.zeros(0, 0, **kw))
        self._cache: dict[str, torch.Tensor] | None = None

    # --- hyperparameters ---
    @property
    def lam(self) -> torch.Tensor:
        """lambda_a = sigma_a^2 / s_a^2, [D]."""
        return torch.exp(2 * (self.log_noise - self.log_signal))

    def _prior_chol(self) -> torch.Tensor:
        eye = torch.eye(self.num_features, dtype=self.dtype)
        return torch.sqrt(self.lam)[:, None, None] * eye

    # --- features ---
    def features(self, zs: torch.Tensor, log_lengthscale: torch.Tensor | None = None):
        """phi of standardised inputs ``[*, d]`` -> ``[*, M]``."""
        ll = self.log_lengthscale if log_lengthscale is None else log_lengthscale
        proj = zs @ (self.omega / torch.exp(ll)).T
        scale = math.sqrt(2.0 / self.num_features)
        return scale * torch.cat([torch.cos(proj), torch.sin(proj)], -1)

    def _inputs(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        z = torch.cat([state.to(self.dtype), action.to(self.dtype)], -1)
        return (z - self.in_mean) / self.in_std

    # --- data ---
    def _data(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardisation-free (z, y) rows from a tensordict of transitions; rejects non-finite."""
        x = td.get(self.state_key).to(self.dtype)
        u = td.get(self.action_key).to(self.dtype)
        xn = td.get(self.next_state_key).to(self.dtype)
        if x.shape[-1] != self.state_dim or xn.shape[-1] != self.state_dim:
            raise ValueError(
                f"the model has state_dim={self.state_dim}, the data's {self.state_key} has "
                f"{x.shape[-1]} entries and {self.next_state_key} {xn.shape[-1]}: build the model "
                "with the state's size (the energy state has 10, 11 with the dissipated work of "
                "EnergyAbstraction(dissipation=True))"
            )
        z = torch.cat([x, u], -1).reshape(-1, self.in_dim)
        y = (xn - x).reshape(-1, self.state_dim)
        bad = ~(torch.isfinite(z).all(-1) & torch.isfinite(y).all(-1))
        if bad.any():
            rows = bad.nonzero().squeeze(-1)
            raise ValueError(
                f"{int(bad.sum())} of {len(bad)} transitions have NaN/inf in "
                f"{self.state_key}, {self.action_key} or {self.next_state_key} (flattened rows "
                f"{rows[:10].tolist()}{' ...' if len(rows) > 10 else ''}); drop or repair them "
                "before fitting: the model was not changed"
            )
        return z, y

    def _standardise(self, z, y):
        return (z - self.in_mean) / self.in_std, (y - self.out_mean) / self.out_std

    # --- learning ---
    def fit(
        self,
        td: TensorDictBase,
        optimize: bool = True,
        refit_scalers: bool = True,
        iterations: int = 100,
        lr: float = 0.05,
        max_points: int = 2000,
    ) -> dict[str, float]:
        """Batch fit on all transitions in ``td`` (any batch shape). Returns fit statistics."""
        z, y = self._data(td)
        if len(z) == 0:
            raise ValueError("model.fit got no transitions")
        if refit_scalers:
            self.in_mean.copy_(z.mean(0))
            self.in_std.copy_(_scale(z))
            self.out_mean.copy_(y.mean(0))
            self.out_std.copy_(_scale(y))
        zs, ys = self._standardise(z, y)
        self._track_range(td)
        stats = {}
        optimize = optimize and len(zs) > 1
        if optimize:
            stats.update(self._optimize(zs, ys, iterations, lr, max_points))
        phi = self.features(zs)
        gram = phi.T @ phi
        eye = torch.eye(self.num_features, dtype=self.dtype)
        self.chol.copy_(_safe_cholesky(gram + self.lam[:, None, None] * eye))
        if self.residual_points:
            zr, lr = _pivoted_cholesky(zs / torch.exp(self.log_lengthscale), self.residual_points)
            self.residual_z, self.residual_chol = zr, lr
            stats["residual_points"] = len(zr)
        self.b.copy_(phi.T @ ys)
        self.yy.copy_((ys * ys).sum(0))
        self.count.fill_(len(zs))
        self._cache = None
        stats["nll_per_point"] = float(-self.log_marginal_likelihood().sum() / len(zs))
        stats["points"] = len(zs)
        if optimize and self.calibration_folds >= 2 and len(zs) >= 2 * self.calibration_folds:
            cal = self._calibration(phi, ys, gram)
            # scaling noise and signal variance together keeps lambda, the factors and the
            # posterior mean: only the predictive (and weight-sample) spread changes
            self.log_calibration.copy_(cal)
            self.log_noise.add_(cal)
            self.log_signal.add_(cal)
            self._cache = None
            stats["calibration"] = float(torch.exp(cal).mean())
        return stats

    def _calibration(self, phi, ys, gram) -> torch.Tensor:
        """log c_a, [D]: the factor on output a's predictive standard deviation that makes 95% of
        blocked cross-validation residuals fall inside the 95% interval.

        The marginal likelihood sets the noise from in-sample residuals; held-out trials have
        larger ones (measured on the simulated energy data: in-sample coverage 0.95, held-out
        trials 0.86, with epistemic variance under 10% of the total). Contiguous blocks of the
        (time-ordered) data are held out whole, so the correlated neighbours of a held-out
        transition are not in its fit and the residuals show the held-out-trial error; a
        quantile, not the mean square, so that the few 10-sigma transients at force steps do
        not inflate every interval."""
        n, k, d = len(phi), self.calibration_folds, self.state_dim
        edges = torch.linspace(0, n, k + 1).round().long().tolist()
        eye = torch.eye(self.num_features, dtype=self.dtype)
        b, noise, z = phi.T @ ys, torch.exp(2 * self.log_noise), []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            pf, yf = phi[lo:hi], ys[lo:hi]
            chol = _safe_cholesky(gram - pf.T @ pf + self.lam[:, None, None] * eye)
            w = torch.cholesky_solve((b - pf.T @ yf).T.unsqueeze(-1), chol).squeeze(-1)
            v = solve_triangular(chol, pf.T.expand(d, *pf.T.shape), upper=False)  # [D, M, n_f]
            var = noise * (1.0 + (v * v).sum(-2).T)
            z.append(((yf - pf @ w.T) / var.sqrt()).abs())
        q = torch.quantile(torch.cat(z), 0.95, dim=0)
        return torch.log(q / _Z95)

    def _optimize(self, zs, ys, iterations, lr, max_points) -> dict[str, float]:
        if len(zs) > max_points:
            g = torch.Generator().manual_seed(int(self.count) + len(zs))
            idx = torch.randperm(len(zs), generator=g)[:max_points]
            zs, ys = zs[idx], ys[idx]
        # float64 whatever the model's dtype: the eigenvalues of Phi^T Phi must resolve lambda
        zs, ys, omega = zs.double(), ys.double(), self.omega.detach().double().clone()
        cal = self.log_calibration.double()  # start from the uncalibrated optimum
        params = [
            self.log_lengthscale.detach().double().requires_grad_(True),
            (self.log_signal.detach().double() - cal).requires_grad_(True),
            (self.log_noise.detach().double() - cal).requires_grad_(True),
        ]
        if self.learn_frequencies:
            omega.requires_grad_(True)
        opt = torch.optim.Adam(params + [omega] * self.learn_frequencies, lr=lr)
        n = len(zs)
        with torch.enable_grad():
            for _ in range(iterations):
                opt.zero_grad()
                loss = -_log_ml(zs, ys, omega, *params).sum() / n
                if self.learn_frequencies:
                    loss = loss + self.frequency_prior * 0.5 * omega.pow(2).sum() / n
                loss.backward()
                opt.step()
                with torch.no_grad():
                    params[2].clamp_(min=math.log(1e-3))  # noise floor, standardised units
        with torch.no_grad():
            self.log_lengthscale.copy_(params[0])
            self.log_signal.copy_(params[1])
            self.log_noise.copy_(params[2])
            self.omega.copy_(omega)
            self.log_calibration.zero_()
        return {"hyper_nll_per_point": float(loss.detach())}

    def update(self, td: TensorDictBase) -> None:
        """Add transitions with exact rank-one Cholesky updates (O(D M^2) per sample)."""
        z, y = self._data(td)
        zs, ys = self._standardise(z, y)
        self._track_range(td, extend=True)
        phi = self.features(zs)
        chol = self.chol
        for k in range(len(phi)):
            chol = _chol_rank_one_update(chol, phi[k])
        self.chol.copy_(chol)
        self.b.add_(phi.T @ ys)
        self.yy.add_((ys * ys).sum(0))
        self.count.add_(len(zs))
        self._cache = None

    def _track_range(self, td: TensorDictBase, extend: bool = False) -> None:
        states = torch.cat(
            [
                td.get(self.state_key).to(self.dtype).reshape(-1, self.state_dim),
                td.get(self.next_state_key).to(self.dtype).reshape(-1, self.state_dim),
            ]
        )
        lo, hi = states.min(0).values, states.max(0).values
        if extend and torch.isfinite(self.state_min).all():
            lo, hi = torch.minimum(lo, self.state_min), torch.maximum(hi, self.state_max)
        self.state_min.copy_(lo)
        self.state_max.copy_(hi)

    def log_marginal_likelihood(self) -> torch.Tensor:
        """Exact log p(Y) per output from the stored statistics, standardised units: [D]."""
        return _log_ml_from_stats(
            self.chol, self.b, self.yy, int(self.count), self.lam, self.log_noise
        )

    # --- posterior ---
    def _posterior(self) -> dict[str, torch.Tensor]:
        if self._cache is None:
            mean = torch.cholesky_solve(self.b.T.unsqueeze(-1), self.chol).squeeze(-1)  # [D, M]
            gram = self.chol[0] @ self.chol[0].T - self.lam[0] * torch.eye(
                self.num_features, dtype=self.dtype
            )
            evals, evecs = torch.linalg.eigh(0.5 * (gram + gram.T))
            evals = evals.clamp_min(0.0)
            self._cache = {
                "mean": mean,
                "evecs": evecs,
                "inv_eig": 1.0 / (evals[None, :] + self.lam[:, None]),  # [D, M]
                "signal": torch.exp(2 * self.log_signal),  # s_a^2, [D]
            }
        return self._cache

    def predict_standardised(self, zs: torch.Tensor):
        """Mean [*, D], epistemic and aleatoric variance [*, D] of the standardised delta."""
        post = self._posterior()
        phi = self.features(zs)
        mean = phi @ post["mean"].T
        psi = phi @ post["evecs"]
        noise = torch.exp(2 * self.log_noise)
        epi = noise * ((psi * psi) @ post["inv_eig"].T)
        if len(self.residual_z):
            epi = torch.addcmul(epi, self.residual_variance(zs).unsqueeze(-1), post["signal"])
        return mean, epi, noise.expand_as(mean)

    def residual_variance(self, zs: torch.Tensor) -> torch.Tensor:
        """1 - k_R(z)^T K_RR^-1 k_R(z) of standardised inputs ``[*, d]`` -> ``[*]``: the share of
        the prior variance the inducing points do not explain (0 at them, 1 far from them; zeros
        without ``residual_points``). Output a's residual variance is s_a^2 times it."""
        if not len(self.residual_z):
            return zs.new_zeros(zs.shape[:-1])
        inv_l2, proj, half_sq, linv_t = self._residual_constants()[:4]
        # k(z, a_i) = exp(z.a_i / l^2 - |z / l|^2 / 2 - |a_i|^2 / 2), a_i in lengthscale units
        k = torch.exp(zs @ proj + (half_sq - 0.5 * (zs * zs) @ inv_l2))
        v = k @ linv_t  # L^-1 k, [*, R]
        return (1.0 - (v * v).sum(-1)).clamp_min(0)

    def _residual_constants(self):
        """What ``residual_variance`` and ``_expected_residual`` reuse (cached with the
        posterior): 1 / l^2 [d, 1], the points' projection [d, R], -|a_i|^2 / 2 [R], L^-T [R, R],
        K^-1 [R, R] and exp(-|a_i - a_j|^2 / 4) [R, R]."""
        post = self._posterior()
        if "residual" not in post:
            inv_l = torch.exp(-self.log_lengthscale)
            a = self.residual_z
            eye = torch.eye(len(a), dtype=self.dtype)
            linv = solve_triangular(self.residual_chol, eye, upper=False)
            aa = (a * a).sum(-1)
            pair = aa[:, None] + aa[None, :] - 2 * a @ a.T  # |a_i - a_j|^2
            post["residual"] = ((inv_l * inv_l).unsqueeze(-1), (a * inv_l).T.contiguous(),
                                -0.5 * aa, linv.T.contiguous(), linv.T @ linv,
                                torch.exp(-0.25 * pair))  # fmt: skip
        return post["residual"]

    def predict(self, state: torch.Tensor, action: torch.Tensor):
        """Next-state mean, epistemic and aleatoric variance (raw units), each ``[*, D]``."""
        mean, epi, ale = self.predict_standardised(self._inputs(state, action))
        s2 = self.out_std**2
        return state.to(self.dtype) + self.out_mean + self.out_std * mean, epi * s2, ale * s2

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mean, epi, ale = self.predict(
            tensordict.get(self.state_key), tensordict.get(self.action_key)
        )
        tensordict.set(self.next_state_key, mean)
        tensordict.set(self.var_key, epi + ale)
        tensordict.set(self.epistemic_key, epi)
        tensordict.set(self.aleatoric_key, ale)
        return tensordict

    # --- Gaussian inputs: exact moment matching of the features ---
    def moment_match(self, mean_x: torch.Tensor, cov_x: torch.Tensor, action: torch.Tensor):
        """x ~ N(mean_x [*, D], cov_x [*, D, D]), u deterministic [*, A] ->
        (mean of x_next [*, D], cov of x_next [*, D, D]).

        Exact first and second moments of x_next = x + delta under the model's predictive
        distribution (delta's epistemic and aleatoric variance included)."""
        post = self._posterior()
        dtype = self.dtype
        mean_x, cov_x, action = mean_x.to(dtype), cov_x.to(dtype), action.to(dtype)
        dx = self.state_dim
        # standardised input: zs = (z - m) / s, with u deterministic
        mz = self._inputs(mean_x, action)
        inv_s = 1.0 / self.in_std[:dx]
        cov_zs = torch.zeros(*cov_x.shape[:-2], self.in_dim, self.in_dim, dtype=dtype)
        cov_zs[..., :dx, :dx] = cov_x * inv_s[:, None] * inv_s[None, :]
        w = self.omega / torch.exp(self.log_lengthscale)  # [K, d]
        c = 2.0 / self.num_features
        mu_p = mz @ w.T  # [*, K]
        var_p = torch.einsum("kd,...de,ke->...k", w, cov_zs, w)
        damp = torch.exp(-0.5 * var_p)
        e_cos, e_sin = damp * torch.cos(mu_p), damp * torch.sin(mu_p)
        e_phi = math.sqrt(c) * torch.cat([e_cos, e_sin], -1)  # [*, M]
        # E[phi phi^T] from cos/sin products of sums and differences of the projections
        sw = torch.einsum("kd,...de->...ke", w, cov_zs)  # Sigma w_k, [*, K, d]
        cross = torch.einsum("...kd,ld->...kl", sw, w)  # w_k^T Sigma w_l
        vd = var_p[..., :, None] + var_p[..., None, :] - 2 * cross
        vs = var_p[..., :, None] + var_p[..., None, :] + 2 * cross
        md = mu_p[..., :, None] - mu_p[..., None, :]
        ms = mu_p[..., :, None] + mu_p[..., None, :]
        ed, es = torch.exp(-0.5 * vd), torch.exp(-0.5 * vs)
        cc = 0.5 * (ed * torch.cos(md) + es * torch.cos(ms))
        ss = 0.5 * (ed * torch.cos(md) - es * torch.cos(ms))
        sc = 0.5 * (es * torch.sin(ms) + ed * torch.sin(md))  # E[sin_k cos_l]
        e_pp = c * torch.cat(
            [torch.cat([cc, sc.transpose(-1, -2)], -1), torch.cat([sc, ss], -1)], -2
        )  # [*, M, M]
        beta = post["mean"]  # [D, M]
        mean_f = e_phi @ beta.T  # [*, D]
        cov_phi = e_pp - e_phi[..., :, None] * e_phi[..., None, :]
        cov_f = torch.einsum("am,...mn,bn->...ab", beta, cov_phi, beta)
        # epistemic: sigma_a^2 tr(A_a^-1 E[phi phi^T]) in the shared eigenbasis; plus noise
        q = post["evecs"]
        e_pp_q = torch.einsum("mi,...mn,ni->...i", q, e_pp, q)  # diag of Q^T E Q
        noise = torch.exp(2 * self.log_noise)
        epi = noise * (e_pp_q @ post["inv_eig"].T)
        if len(self.residual_z):
            res = self._expected_residual(mz, cov_zs)  # [*]
            epi = epi + post["signal"] * res.unsqueeze(-1)
        cov_f = cov_f + torch.diag_embed(epi + noise)
        # input-output covariance Cov(zs, f) via Stein's lemma: E[zs phi] = mz E[phi] + Sigma dE
        d_cos = -torch.einsum("...kd,...k->...kd", sw, e_sin)  # Sigma w_k * (-E[sin])
        d_sin = torch.einsum("...kd,...k->...kd", sw, e_cos)
        cov_z_phi = math.sqrt(c) * torch.cat([d_cos, d_sin], -2)  # [*, M, d]
        cov_zf = torch.einsum("...md,am->...da", cov_z_phi, beta)  # [*, d, D]
        # back to raw units, delta formulation
        s_y = self.out_std
        cov_x_delta = (self.in_std[:dx, None] * cov_zf[..., :dx, :]) * s_y[None, :]
        mean_next = mean_x + self.out_mean + s_y * mean_f
        cov_delta = cov_f * s_y[:, None] * s_y[None, :]
        cov_next = cov_x + cov_delta + cov_x_delta + cov_x_delta.transpose(-1, -2)
        return mean_next, 0.5 * (cov_next + cov_next.transpose(-1, -2))

    def _expected_residual(self, mz: torch.Tensor, cov_zs: torch.Tensor) -> torch.Tensor:
        """E[residual_variance(zs)] for zs ~ N(mz [*, d], cov_zs [*, d, d]), exact.

        In lengthscale units (u = zs / l, S its covariance) the product of two unit kernels is
        k(u, a) k(u, b) = exp(-|a - b|^2 / 4) exp(-|u - c|^2), c = (a + b) / 2, and
        E exp(-|u - c|^2) = det(I + 2 S)^-1/2 exp(-(mu - c)^T (I / 2 + S)^-1 (mu - c) / 2)."""
        inv_l = torch.exp(-self.log_lengthscale)
        mu = mz * inv_l  # [*, d]
        s = cov_zs * inv_l[:, None] * inv_l[None, :]
        eye = torch.eye(self.in_dim, dtype=self.dtype)
        b = torch.linalg.inv(0.5 * eye + s)  # [*, d, d]
        det = torch.linalg.det(eye + 2 * s)  # [*]
        a = self.residual_z  # [R, d]
        dev = mu.unsqueeze(-2) - a  # [*, R, d]: mu - a_i
        g = torch.einsum("...id,...de,...je->...ij", dev, b, dev)  # [*, R, R]
        quad = 0.25 * (g.diagonal(dim1=-2, dim2=-1)[..., :, None]
                       + g.diagonal(dim1=-2, dim2=-1)[..., None, :] + 2 * g)  # fmt: skip
        kinv, root_pair = self._residual_constants()[4:]
        ekk = root_pair * torch.exp(-0.5 * quad) / det.sqrt()[..., None, None]  # E[k k^T]
        # tr(K^-1 E[k k^T]): both symmetric, so the sum of their elementwise product, O(R^2)
        return (1.0 - (kinv * ekk).sum((-2, -1))).clamp_min(0)

    def rollout_moments(self, mean_x0: torch.Tensor, cov_x0: torch.Tensor, actions: torch.Tensor):
        """Chain ``moment_match`` over actions ``[*, H, A]``: means ``[*, H, D]``, covs
        ``[*, H, D, D]`` of x_1..x_H."""
        means, covs = [], []
        m, s = mean_x0, cov_x0
        for h in range(actions.shape[-2]):
            m, s = self.moment_match(m, s, actions[..., h, :])
            means.append(m)
            covs.append(s)
        return torch.stack(means, -2), torch.stack(covs, -3)

    # --- particles ---
    def sample_weights(
        self,
        num: int,
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
    ) -> torch.Tensor:
        """Posterior weight samples ``[num, D, M]`` (standardised units), in ``dtype`` (default:
        the model's; a planner's float32 draws 4x faster).

        The outputs' posteriors share the eigenbasis Q of Phi^T Phi (A_a = Q (E + lambda_a) Q^T),
        so w_a = mean_a + sigma_a Q (E + lambda_a)^-1/2 eps_a for all outputs and samples is one
        M x M matrix product, not D triangular ones."""
        post = self._posterior()
        dtype = self.dtype if dtype is None else dtype
        key = f"sample_{dtype}"
        if key not in post:
            scale = torch.exp(self.log_noise)[:, None] * torch.sqrt(post["inv_eig"])  # [D, M]
            post[key] = tuple(
                v.to(dtype).contiguous() for v in (post["evecs"], scale.T, post["mean"])
            )
        q, scale, mean = post[key]  # [M, M], [M, D], [D, M]
        eps = torch.randn(self.num_features, self.state_dim, num, generator=generator,
                          dtype=dtype)  # fmt: skip
        dev = torch.mm(q, (eps * scale.unsqueeze(-1)).view(self.num_features, -1))
        return mean + dev.view(self.num_features, self.state_dim, num).permute(2, 1, 0)

    def predict_with_weights(self, state, action, weights, noise: torch.Tensor | None = None):
        """Next state under weight samples: ``state``/``action`` ``[P, *, .]``, ``weights``
        ``[P, D, M]``; ``noise`` (standard normal ``[P, *, D]``) adds the aleatoric part."""
        phi = self.features(self._inputs(state, action))  # [P, *, M]
        flat = phi.reshape(phi.shape[0], -1, self.num_features)
        delta = torch.einsum("pbm,pdm->pbd", flat, weights).reshape(*phi.shape[:-1], -1)
        if noise is not None:
            delta = delta + torch.exp(self.log_noise) * noise
        return state.to(self.dtype) + self.out_mean + self.out_std * delta

    # --- state ---
    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        if "log_calibration" not in state_dict:  # saved before calibration existed
            state_dict = {**state_dict, "log_calibration": torch.zeros_like(self.log_calibration)}
        if "residual_z" not in state_dict:  # saved before residual points existed: none
            state_dict = {**state_dict, "residual_z": self.residual_z.new_zeros(0, self.in_dim),
                          "residual_chol": self.residual_chol.new_zeros(0, 0)}  # fmt: skip
        for name in ("residual_z", "residual_chol"):  # each fit chooses R: take the saved size
            setattr(self, name, torch.empty_like(state_dict[name], dtype=self.dtype))
        out = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self._cache = None
        return out


def _scale(v: torch.Tensor) -> torch.Tensor:
    """Standard deviation per column; 1 where a column is (nearly) constant in the data: a
    constant input carries no information, and dividing by ~0 would make any later value
    of it an extreme extrapolation."""
    if len(v) < 2:
        return torch.ones_like(v[0])
    std = v.std(0, correction=0)
    return torch.where(std > 1e-8 * (1 + v.abs().mean(0)), std, torch.ones_like(std))


def _pivoted_cholesky(u: torch.Tensor, rank: int, tol: float = 1e-6):
    """Greedy Nystrom points of the unit squared-exponential kernel on ``u [N, d]`` (inputs in
    lengthscale units): each step takes the point whose prior variance the points so far explain
    least (pivoted Cholesky), until ``rank`` points or every point's unexplained variance is under
    ``tol``. Returns (points [R, d], L [R, R] with L L^T = K(points, points)), O(N R^2)."""
    n = len(u)
    rank = min(rank, n)
    diag = torch.ones(n, dtype=u.dtype)  # k(u, u) - Q(u, u)
    rows = torch.zeros(rank, n, dtype=u.dtype)  # L^-1 k(points, u)
    order = []
    uu = (u * u).sum(-1)
    for r in range(rank):
        i = int(torch.argmax(diag))
        if diag[i] < tol:
            break
        order.append(i)
        k = torch.exp(-0.5 * (uu + uu[i] - 2 * u @ u[i]).clamp_min(0))
        rows[r] = (k - rows[:r].T @ rows[:r, i]) / torch.sqrt(diag[i])
        diag = (diag - rows[r] ** 2).clamp_min(0)
        diag[i] = 0.0
    points = u[torch.tensor(order, dtype=torch.long)].clone()
    sq = (points * points).sum(-1)
    gram = torch.exp(-0.5 * (sq[:, None] + sq[None, :] - 2 * points @ points.T).clamp_min(0))
    return points, _safe_cholesky(gram)


def _chol_rank_one_update(chol: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
    """L' with L' L'^T = L L^T + phi phi^T for a batch of lower factors ``[D, M, M]``, O(D M^2).

    L' = L C with C the Cholesky factor of I + v v^T (v = L^-1 phi), which has the closed form
    C_kk = sqrt(b_k / b_{k-1}), C_ik = v_i v_k / sqrt(b_k b_{k-1}) (i > k), b_k = 1 + sum_{j<=k}
    v_j^2; the product needs only reverse cumulative sums of L's columns.
    """
    d, m, _ = chol.shape
    v = solve_triangular(chol, phi.expand(d, m).unsqueeze(-1), upper=False).squeeze(-1)
    beta = 1.0 + torch.cumsum(v * v, -1)
    beta_prev = torch.cat([torch.ones_like(beta[:, :1]), beta[:, :-1]], -1)
    diag = torch.sqrt(beta / beta_prev)
    w = v / torch.sqrt(beta * beta_prev)
    lv = chol * v.unsqueeze(-2)
    tail = lv.sum(-1, keepdim=True) - lv.cumsum(-1)  # column k: sum of L[:, i] v_i over i > k
    return torch.addcmul(chol * diag.unsqueeze(-2), tail, w.unsqueeze(-2))


def _safe_cholesky(a: torch.Tensor, tries: int = 8) -> torch.Tensor:
    """Cholesky factor of the SPD matrices ``a [*, M, M]``; where round-off makes one not
    positive definite (a tiny noise-to-signal ratio over nearly collinear features: measured, a
    learning run's hyperparameter step failed at order 124 of 256), adds the least jitter
    1e-10, 1e-9, ... x its mean diagonal that works, as GP libraries do. Differentiable."""
    chol, info = torch.linalg.cholesky_ex(a)
    if not bool((info > 0).any()):
        return chol
    scale = a.diagonal(dim1=-2, dim2=-1).mean(-1).abs()[..., None, None]
    eye = torch.eye(a.shape[-1], dtype=a.dtype)
    for k in range(tries):
        chol, info = torch.linalg.cholesky_ex(a + (1e-10 * 10**k) * scale * eye)
        if not bool((info > 0).any()):
            return chol
    raise torch.linalg.LinAlgError(
        f"model: the regularised Gram matrix is not positive definite even with jitter "
        f"{1e-10 * 10 ** (tries - 1):g} x its diagonal; the transitions are degenerate (constant "
        "inputs?) or not finite"
    )


def _log_ml_from_stats(chol, b, yy, n, lam, log_noise) -> torch.Tensor:
    """log p(y_a) of Bayesian linear regression from L_a, Phi^T y_a, y_a^T y_a: [D]."""
    m = chol.shape[-1]
    alpha = solve_triangular(chol, b.T.unsqueeze(-1), upper=False).squeeze(-1)  # L^-1 b
    quad = (yy - (alpha * alpha).sum(-1)) / torch.exp(2 * log_noise)
    logdet_a = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    logdet_k = n * 2 * log_noise + logdet_a - m * torch.log(lam)
    return -0.5 * (quad + logdet_k + n * math.log(2 * math.pi))


class _GramLogML(torch.autograd.Function):
    """log p(y_a) of Bayesian linear regression from G = Phi^T Phi, B = Phi^T Y, y_a^T y_a, lambda_a
    and log sigma_a: [D], with the analytic gradient.

    A_a = G + lambda_a I differ only by a multiple of I, so one eigendecomposition G = Q E Q^T
    gives every output's log-determinant, solve and inverse; the gradient with respect to G,

        d log p(y_a) / dG = -(alpha_a alpha_a^T / sigma_a^2 + A_a^-1) / 2,   alpha_a = A_a^-1 b_a,

    summed over the outputs is one M x M product. Same value and gradient as differentiating
    through D Cholesky factors (tested), which costs D factorisations and their backward passes
    per step: measured 3x (M = 128) to 6x (M = 512) faster per marginal-likelihood step."""

    @staticmethod
    def forward(ctx, gram, b, yy, lam, log_noise, n: int):
        evals, q = torch.linalg.eigh(gram)
        evals = evals.clamp_min(0.0)  # G is PSD: round-off only
        inv = 1.0 / (evals[None, :] + lam[:, None])  # [D, M]: eigenvalues of A_a^-1
        qb = q.T @ b  # [M, D]
        fit = (qb.T * qb.T * inv).sum(-1)  # b_a^T A_a^-1 b_a
        s2 = torch.exp(2 * log_noise)
        logdet_k = n * 2 * log_noise - torch.log(inv).sum(-1) - gram.shape[-1] * torch.log(lam)
        ctx.save_for_backward(q, inv, qb, fit, yy, lam, s2)
        ctx.n = n
        return -0.5 * ((yy - fit) / s2 + logdet_k + n * math.log(2 * math.pi))

    @staticmethod
    def backward(ctx, g):
        q, inv, qb, fit, yy, lam, s2 = ctx.saved_tensors
        alpha = q @ (qb * inv.T)  # [M, D]
        w = g / s2
        grad_gram = -0.5 * ((alpha * w) @ alpha.T + (q * (inv.T @ g)) @ q.T)
        grad_b = alpha * w
        grad_lam = -0.5 * g * ((alpha * alpha).sum(0) / s2 + inv.sum(-1) - q.shape[0] / lam)
        grad_log_noise = g * ((yy - fit) / s2 - ctx.n)
        return grad_gram, grad_b, None, grad_lam, grad_log_noise, None


def _log_ml(zs, ys, omega, log_ls, log_signal, log_noise) -> torch.Tensor:
    """Differentiable log marginal likelihood for hyperparameter optimisation: [D]."""
    proj = zs @ (omega / torch.exp(log_ls)).T
    phi = math.sqrt(2.0 / (2 * omega.shape[0])) * torch.cat([torch.cos(proj), torch.sin(proj)], -1)
    lam = torch.exp(2 * (log_noise - log_signal))
    return _GramLogML.apply(phi.T @ phi, phi.T @ ys, (ys * ys).sum(0), lam, log_noise, len(zs))
