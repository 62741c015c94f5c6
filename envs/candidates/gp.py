"""Gaussian process regression of the MI surface over a fixed set of cells (paper section 4.2).

The prediction domain is fixed (the candidate cells of one decision), so the posterior over
it can be kept and updated point by point: adding a training point is a rank-one extension
of the Cholesky factor, and the posterior mean and variance over the whole domain change by
one outer-product term each. With ``L L^T = K(X, X) + sigma_n^2 I`` and
``V = L^{-1} K(X, X_*)``, eq. 6-7 read

    mu_* = V^T L^{-1} y            var_* = k(0) - sum_i V_i^2

and a new point ``x`` with ``l = L^{-1} k(X, x)``, ``d = sqrt(k(0) + sigma_n^2 - l.l)`` adds the
row ``v = (k(x, X_*) - l^T V) / d`` to ``V`` and ``b = (y - l . L^{-1} y) / d`` to ``L^{-1} y``:
``mu_* += b v`` and ``var_* -= v^2``. One BO iteration therefore costs O(n |domain|) instead of a
refit and a fresh prediction. Scikit-learn's GaussianProcessRegressor, refitted and
re-predicted every iteration, measured ~35 ms per fit with hyperparameter search plus ~15-20 ms
per prediction over a 95x95 map here: too slow for 60 iterations per decision. The tests check
this GP against scikit-learn's (same kernel, fixed hyperparameters) and a direct solve.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

SUPPORTED_NU = (0.5, 1.5, 2.5)


def matern(distance: np.ndarray, length_scale: float, nu: float = 2.5) -> np.ndarray:
    """Matérn correlation k(r) of eq. 8 (unit variance) for the half-integer nu in closed form.

    nu = 2.5: (1 + sqrt5 r/l + 5 r^2 / (3 l^2)) exp(-sqrt5 r/l); 1.5 and 0.5 likewise.
    """
    s = np.asarray(distance, dtype=np.float64)
    if nu == 2.5:
        t = s * (math.sqrt(5.0) / length_scale)
        out = np.exp(-t)
        out *= 1.0 + t * (1.0 + t / 3.0)
        return out
    if nu == 1.5:
        t = s * (math.sqrt(3.0) / length_scale)
        out = np.exp(-t)
        out *= 1.0 + t
        return out
    if nu == 0.5:
        return np.exp(-s / length_scale)
    raise ValueError(f"Matern nu must be one of {SUPPORTED_NU}, got {nu}")


def _pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances between the rows of (n, 2) ``a`` and (m, 2) ``b``."""
    d_row = a[:, 0:1] - b[:, 0]
    d_col = a[:, 1:2] - b[:, 1]
    return np.sqrt(d_row * d_row + d_col * d_col)


class MaternKernel:
    """Unit-variance Matérn kernel k(a, b) between (n, 2) and (m, 2) coordinate arrays."""

    def __init__(self, length_scale: float, nu: float = 2.5) -> None:
        if nu not in SUPPORTED_NU:
            raise ValueError(f"Matern nu must be one of {SUPPORTED_NU}, got {nu}")
        self.length_scale, self.nu = float(length_scale), float(nu)

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return matern(_pairwise(np.asarray(a, np.float64), np.asarray(b, np.float64)), self.length_scale, self.nu)


class LatticeMaternKernel(MaternKernel):
    """The Matérn kernel between integer grid cells, read from a table of every cell offset.

    Between cells of an H x W grid the distance only depends on the offset (dr, dc), so the
    (2H - 1) x (2W - 1) kernel values are computed once and a kernel row is one gather.
    """

    def __init__(self, length_scale: float, nu: float, shape: tuple[int, int]) -> None:
        super().__init__(length_scale, nu)
        h, w = shape
        d_row, d_col = np.meshgrid(np.arange(-h + 1, h), np.arange(-w + 1, w), indexing="ij")
        self._table = matern(np.hypot(d_row, d_col), self.length_scale, self.nu)
        self._origin = (h - 1, w - 1)

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.asarray(a).astype(np.int64, copy=False)
        b = np.asarray(b).astype(np.int64, copy=False)
        rows = a[:, 0:1] - b[:, 0] + self._origin[0]
        cols = a[:, 1:2] - b[:, 1] + self._origin[1]
        return self._table[rows, cols]


def log_marginal_likelihood(x: np.ndarray, y: np.ndarray, length_scale: float, nu: float, noise: float) -> float:
    """log p(y | X) of a zero-mean GP with unit signal variance and the given noise variance."""
    k = matern(_pairwise(x, x), length_scale, nu) + noise * np.eye(len(x))
    factor = cho_factor(k, lower=True)
    alpha = cho_solve(factor, y)
    return float(-0.5 * y @ alpha - np.log(np.diag(factor[0])).sum() - 0.5 * len(x) * math.log(2 * math.pi))


def fit_length_scale(
    x: np.ndarray, y: np.ndarray, nu: float, noise: float, grid: np.ndarray
) -> float:
    """The length scale of ``grid`` with the highest marginal likelihood (y already normalised)."""
    scores = [log_marginal_likelihood(x, y, float(ls), nu, noise) for ls in grid]
    return float(grid[int(np.argmax(scores))])


class IncrementalGP:
    """GP posterior over a fixed domain of points, updated one training point at a time.

    Targets are standardised with the mean and standard deviation of the first batch
    (:meth:`fit`), so the prior is zero-mean with unit variance; :attr:`mean` and :attr:`std`
    are returned in the original units.

    Args:
        domain: (N, 2) coordinates where the posterior is kept.
        length_scale: Matérn length scale (in cells).
        nu: Matérn smoothness (paper: 2.5).
        noise: observation noise variance, relative to the (unit) signal variance.
        capacity: the most training points this GP will hold.
        kernel: the kernel to use instead of ``MaternKernel(length_scale, nu)`` (e.g. a
            :class:`LatticeMaternKernel` when the domain is grid cells).
    """

    def __init__(
        self,
        domain: np.ndarray,
        length_scale: float,
        nu: float = 2.5,
        noise: float = 1e-4,
        capacity: int = 256,
        kernel: MaternKernel | None = None,
    ) -> None:
        self.kernel = kernel if kernel is not None else MaternKernel(length_scale, nu)
        self.domain = np.asarray(domain).reshape(-1, 2)
        self.length_scale = self.kernel.length_scale
        self.nu = self.kernel.nu
        self.noise = float(noise)
        self.capacity = capacity
        n = len(self.domain)
        self._x = np.zeros((capacity, 2), dtype=self.domain.dtype)
        self._chol = np.zeros((capacity, capacity))  # lower-triangular factor L
        self._v = np.zeros((capacity, n))  # V = L^{-1} K(X, domain)
        self._beta = np.zeros(capacity)  # L^{-1} y (standardised)
        self._mean = np.zeros(n)  # standardised posterior mean over the domain
        self._var = np.ones(n)  # standardised posterior variance
        self.n = 0
        self._n_targets = 0  # inputs whose target is known (the rest are pending)
        self.y_mean, self.y_std = 0.0, 1.0

    @property
    def x(self) -> np.ndarray:
        return self._x[: self.n]

    @property
    def mean(self) -> np.ndarray:
        """Posterior mean over the domain (eq. 6), original units."""
        return self.y_mean + self.y_std * self._mean

    @property
    def std(self) -> np.ndarray:
        """Posterior standard deviation over the domain (sqrt of eq. 7), original units."""
        return self.y_std * np.sqrt(np.maximum(self._var, 0.0))

    def _k(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.kernel(a, b)

    def fit(self, x: np.ndarray, y: np.ndarray) -> None:
        """Start from a first batch of training points (sets the target standardisation)."""
        x = np.asarray(x).reshape(-1, 2)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if len(x) > self.capacity:
            raise ValueError(f"IncrementalGP: {len(x)} points exceed capacity {self.capacity}")
        self.y_mean = float(y.mean()) if len(y) else 0.0
        std = float(y.std()) if len(y) else 0.0
        self.y_std = std if std > 1e-12 else 1.0
        z = (y - self.y_mean) / self.y_std
        n = len(x)
        self.n = self._n_targets = n
        self._x[:n] = x
        if n == 0:
            return
        chol = np.linalg.cholesky(self._k(x, x) + self.noise * np.eye(n))
        self._chol[:n, :n] = chol
        self._v[:n] = solve_triangular(chol, self._k(x, self.domain), lower=True)
        self._beta[:n] = solve_triangular(chol, z, lower=True)
        self._mean = self._v[:n].T @ self._beta[:n]
        self._var = 1.0 - np.einsum("ij,ij->j", self._v[:n], self._v[:n])

    def add(self, x: np.ndarray, y: float) -> None:
        """Add one training point (rank-one update of the factor and of the posterior)."""
        self.add_input(x)
        self.set_targets([y])

    def add_input(self, x: np.ndarray) -> None:
        """Add a training input whose target comes later (:meth:`set_targets`).

        The posterior variance does not depend on targets, so it is updated at once; the mean
        waits for the target (this is what batch GP-UCB, GP-BUCB, selects with).
        """
        if self.n >= self.capacity:
            raise ValueError(f"IncrementalGP: capacity {self.capacity} reached")
        x = np.asarray(x).reshape(1, 2)
        n = self.n
        if n:
            k_vec = self._k(self._x[:n], x)[:, 0]
            l_vec = solve_triangular(self._chol[:n, :n], k_vec, lower=True, check_finite=False)
        else:
            l_vec = np.zeros(0)
        d = math.sqrt(max(1.0 + self.noise - float(l_vec @ l_vec), 1e-12))
        row = self._k(x, self.domain)[0]
        if n:
            row -= l_vec @ self._v[:n]
        row /= d
        self._chol[n, :n] = l_vec
        self._chol[n, n] = d
        self._v[n] = row
        self._x[n] = x[0]
        self.n = n + 1
        self._var -= row * row

    def set_targets(self, y: np.ndarray | list[float]) -> None:
        """Targets of the inputs added last with :meth:`add_input`, in the same order."""
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        first = self.n - len(y)
        if first < self._n_targets or first < 0:
            raise ValueError(f"IncrementalGP: {len(y)} targets for {self.n - self._n_targets} pending inputs")
        for i, value in zip(range(first, self.n), y):  # forward substitution, one new row each
            z = (value - self.y_mean) / self.y_std
            self._beta[i] = (z - float(self._chol[i, :i] @ self._beta[:i])) / self._chol[i, i]
            self._mean += self._beta[i] * self._v[i]
        self._n_targets = self.n

    def restrict(self, indices: np.ndarray) -> "IncrementalGP":
        """The same posterior kept over a subset of the domain only (cheaper updates there)."""
        indices = np.asarray(indices, dtype=np.int64)
        sub = IncrementalGP.__new__(IncrementalGP)
        sub.domain = self.domain[indices]
        sub.kernel = self.kernel
        sub.length_scale, sub.nu, sub.noise, sub.capacity = self.length_scale, self.nu, self.noise, self.capacity
        sub._x = self._x.copy()
        sub._chol = self._chol.copy()
        sub._v = np.ascontiguousarray(self._v[:, indices])
        sub._beta = self._beta.copy()
        sub._mean = self._mean[indices].copy()
        sub._var = self._var[indices].copy()
        sub.n, sub._n_targets, sub.y_mean, sub.y_std = self.n, self._n_targets, self.y_mean, self.y_std
        return sub
