"""Candidate actions by GPR + Bayesian optimisation of the MI surface (paper section 4, Fig. 2).

Global round: ``n_initial`` (N_GPR = 40) cells from a scrambled 2D Sobol sequence over the safe
known-free cells get their exact MI (eq. 5); a Matérn GP (eq. 6-8, nu = 2.5) predicts the MI
surface over every safe cell; up to ``n_bo`` (N_BO_max = 60) GP-UCB iterations (eq. 9,
kappa = 5) evaluate the exact MI at ``argmax mu + kappa sigma`` and update the GP. The loop stops
early once the GP has converged: when the largest posterior standard deviation left over the
domain is below ``converge_std`` times the prior one (nothing left to learn anywhere). Then the
``n_global`` (N_G_action = 20) cells of highest posterior mean, pairwise at least
``min_spacing`` cells apart (greedy non-maximum suppression), are the global candidates.

Local round: ``n_local_bo`` (N_L_BO = 20) more GP-UCB samples among the safe cells within
``local_window`` (default: the sensor radius) of the robot; the ``n_local`` (N_L_action = 5) of
highest posterior mean there, spaced the same way from each other (and distinct from the
global ones: they may lie close to them, so that the robot always has nearby choices), are
the local candidates.

Every candidate is known free, reachable and has clearance (see
:func:`envs.candidates.domain.safe_cells`); candidates whose exact MI is zero are dropped,
so a fully explored map gives no candidates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ..world import ExplorationWorld
from .base import CandidateSet, register_source
from .domain import near_robot, safe_cells, spaced_global_and_local
from .gp import IncrementalGP, LatticeMaternKernel, fit_length_scale
from .sobol import sobol_draws


@dataclass
class BORun:
    """Everything one sampling round did, for figures and diagnostics (paper Fig. 3)."""

    domain: np.ndarray  # (N, 2) safe cells
    initial: np.ndarray  # (N_GPR, 2) Sobol samples
    initial_mi: np.ndarray
    bo: np.ndarray  # (n, 2) global BO samples, in order
    bo_mi: np.ndarray
    local_domain: np.ndarray  # indices into domain
    local: np.ndarray  # (m, 2) local BO samples
    local_mi: np.ndarray
    mean_initial: np.ndarray  # (N,) posterior mean after the Sobol samples
    mean_global: np.ndarray  # (N,) after the global BO iterations
    std_global: np.ndarray
    mean_local: np.ndarray  # (len(local_domain),) after the local round
    length_scale: float = 0.0
    converged_after: int | None = None  # BO iterations run before convergence, if it stopped early
    candidates: CandidateSet = field(default_factory=CandidateSet.empty)


@register_source("bo")
@dataclass(frozen=True)
class BOSource:
    """GPR + BO candidate sampler; defaults are the paper's (Table 2, section 4)."""

    n_initial: int = 40  # N_GPR
    n_bo: int = 60  # N_BO_max
    n_global: int = 20  # N_G_action
    n_local_bo: int = 20  # N_L_BO
    n_local: int = 5  # N_L_action
    kappa: float = 5.0  # GP-UCB trade-off (eq. 9)
    batch_size: int = 1  # exact-MI evaluations per GP update: 1 = the paper's sequential BO
    nu: float = 2.5  # Matérn smoothness (eq. 8)
    length_scale: float | None = None  # None: marginal-likelihood choice from length_scale_grid
    length_scale_grid: tuple[float, ...] = (2.0, 3.0, 4.0, 6.0, 8.0, 11.0, 16.0, 24.0)
    noise: float = 1e-4  # observation noise variance relative to the signal variance
    converge_std: float = 0.05  # stop BO when max posterior std < this * prior std
    local_window: float | None = None  # None: the sensor radius
    min_clearance: int = 1  # free cells required between a candidate and a known obstacle
    min_spacing: float = 5.0  # cells between chosen candidates

    def __call__(self, world: ExplorationWorld, rng: np.random.Generator, robot: int = 0) -> CandidateSet:
        return self.run(world, rng, robot).candidates

    # ----------------------------------------------------------------- one round
    def run(self, world: ExplorationWorld, rng: np.random.Generator, robot: int = 0) -> BORun:
        """Run the global and the local round for one robot; returns the candidates and the trace."""
        domain = safe_cells(world, self.min_clearance, robot)
        empty2 = np.zeros((0, 2), dtype=np.int64)
        nothing = np.zeros(0)
        if len(domain) == 0:
            return BORun(domain, empty2, nothing, empty2, nothing, np.zeros(0, np.int64), empty2, nothing,
                         nothing, nothing, nothing, nothing)

        initial_idx = self._sobol_cells(world, domain, rng)
        initial_mi = world.mi_gain(domain[initial_idx]).astype(np.float64)
        length_scale = self.length_scale or self._fit_length_scale(domain[initial_idx], initial_mi)
        capacity = len(initial_idx) + self.n_bo + self.n_local_bo
        kernel = LatticeMaternKernel(length_scale, self.nu, world.map.shape)
        gp = IncrementalGP(domain, length_scale, self.nu, self.noise, capacity=capacity, kernel=kernel)
        gp.fit(domain[initial_idx], initial_mi)
        mean_initial = gp.mean.copy()

        sampled = np.zeros(len(domain), dtype=bool)
        sampled[initial_idx] = True
        bo_idx, bo_mi, converged = self._optimise(world, gp, domain, sampled, self.n_bo)
        mean_global, std_global = gp.mean.copy(), gp.std.copy()

        local_domain = near_robot(world, domain, self.local_window, robot)
        local_gp = gp.restrict(local_domain)
        local_idx, local_mi, _ = self._optimise(world, local_gp, domain[local_domain], sampled[local_domain],
                                                self.n_local_bo, stop_early=False)
        chosen_global, chosen_local = spaced_global_and_local(
            domain, mean_global, local_domain, self.n_global, self.n_local, self.min_spacing,
            local_scores=local_gp.mean)

        points = np.concatenate([domain[chosen_global], domain[chosen_local]])
        is_local = np.r_[np.zeros(len(chosen_global), bool), np.ones(len(chosen_local), bool)]
        mi = world.mi_gain(points) if len(points) else np.zeros(0, dtype=np.int64)
        keep = mi > 0
        candidates = CandidateSet(points[keep], is_local[keep], mi[keep])
        return BORun(
            domain=domain,
            initial=domain[initial_idx],
            initial_mi=initial_mi,
            bo=domain[bo_idx],
            bo_mi=bo_mi,
            local_domain=local_domain,
            local=domain[local_domain][local_idx],
            local_mi=local_mi,
            mean_initial=mean_initial,
            mean_global=mean_global,
            std_global=std_global,
            mean_local=local_gp.mean.copy(),
            length_scale=length_scale,
            converged_after=converged,
            candidates=candidates,
        )

    # ----------------------------------------------------------------- pieces
    def _sobol_cells(self, world: ExplorationWorld, domain: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Indices into ``domain`` of the cells nearest to scrambled Sobol points over its box."""
        n = min(self.n_initial, len(domain))
        lo = domain.min(axis=0)
        span = domain.max(axis=0) - lo + 1
        # nearest domain cell of every cell of the box: one Euclidean distance transform
        in_domain = np.zeros(tuple(span), dtype=bool)
        in_domain[tuple((domain - lo).T)] = True
        _, (near_r, near_c) = ndimage.distance_transform_edt(~in_domain, return_indices=True)
        index_of = np.full(tuple(span), -1, dtype=np.int64)
        index_of[tuple((domain - lo).T)] = np.arange(len(domain))
        draws = sobol_draws(n, rng)  # a power-of-two draw first, then doubling while cells repeat
        chosen = np.empty(0, dtype=np.int64)
        while len(chosen) < n:
            unit = next(draws, None)
            if unit is None:  # 65k points have hit every cell of any box of a few thousand cells
                break
            cells = np.minimum((unit * span).astype(np.int64), span - 1)
            hits = index_of[near_r[cells[:, 0], cells[:, 1]], near_c[cells[:, 0], cells[:, 1]]]
            hits = hits[~np.isin(hits, chosen)]
            _, first = np.unique(hits, return_index=True)  # new cells, in Sobol order
            chosen = np.concatenate([chosen, hits[np.sort(first)][: n - len(chosen)]])
        return chosen

    def _fit_length_scale(self, x: np.ndarray, y: np.ndarray) -> float:
        std = y.std()
        z = (y - y.mean()) / (std if std > 1e-12 else 1.0)
        return fit_length_scale(x.astype(np.float64), z, self.nu, self.noise, np.asarray(self.length_scale_grid))

    def _optimise(
        self,
        world: ExplorationWorld,
        gp: IncrementalGP,
        cells: np.ndarray,
        sampled: np.ndarray,
        iterations: int,
        stop_early: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, int | None]:
        """GP-UCB (eq. 9): evaluate the exact MI at argmax mu + kappa sigma, update, repeat.

        With ``batch_size`` q > 1 this is GP-BUCB: q maximisers are chosen in turn, each after
        the variance update of the ones before (the mean waits), and their exact MI is computed
        in one vectorised call. q = 1 is the sequential loop of the paper.
        """
        sampled = sampled.copy()
        picked: list[int] = []
        values: list[float] = []
        converged = None
        flat = world.belief.flat_index(cells)
        belief_flat = world.belief.padded.reshape(-1)
        width = world.belief.padded_width
        while len(picked) < iterations and not sampled.all():  # BO iterations
            if stop_early and gp.std.max() < self.converge_std * gp.y_std:
                converged = len(picked)
                break
            batch: list[int] = []
            for _ in range(min(self.batch_size, iterations - len(picked))):
                if sampled.all():
                    break
                acquisition = np.where(sampled, -np.inf, gp.mean + self.kappa * gp.std)
                best = int(np.argmax(acquisition))
                gp.add_input(cells[best])
                sampled[best] = True
                batch.append(best)
            y = world.sensor.gain(belief_flat, width, flat[batch]).astype(np.float64)
            gp.set_targets(y)
            picked += batch
            values += y.tolist()
        return np.array(picked, dtype=np.int64), np.array(values), converged
