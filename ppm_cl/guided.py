"""Guided emission: each light's share of the photons learnt from what the camera sees.

With ``guided_emission`` the photon pass picks light group g (one of :attr:`Scene.lights`; an
area light's triangles stay in proportion to their power within it) with probability ``Q_g``
instead of its power share ``P_g``, and every photon of g carries ``P_g / Q_g`` times the flux it
would carry when picked by power (cl/photons.cl, ``em_weight``): the expected flux of every light,
and so every pass's estimate, is unchanged -- only the variance moves. ``Q`` is frozen over a
block of ``block_passes`` passes (the project's one block notion, ppm_cl.progressive.block_last_pass)
and relearnt after the block's last pass from that pass's photons, so the passes within a block are
independent given the block's start (as with the adaptive radius, ppm_cl.adaptive).

The rule (docs/error-framework.md, "Guided emission"). A pass's estimate at pixel p is a sum over
photons of ``c_i = W_p K_i Phi_i / R_p^2``; group g's photons number ``N Q_g`` on average and carry
``Phi ~ 1 / Q_g``, so its part of the pass's variance is ``m_g,p / Q_g`` with ``m_g,p`` not
depending on Q. Summed over pixels with weights ``w_p`` (1, or ``1 / max(L_p, floor)^2`` with
``relative``: the error the target measures), the image's variance is ``sum_g M_g / Q_g``, least at
``Q_g ~ sqrt(M_g)``. The learning pass measures, per group, ``S_g = sum_p w_p W_p^2 / R_p^4 sum_i K_i
Phi_i^2`` over the group's photons near each hitpoint (the gather run on planes of Phi_Y^2,
cl/gather.cl ``guided_planes``; K stands in for K^2, the same factor for every group), whose
expectation is ``M_g / (N Q_g)`` up to that constant: so ``Q_g S_g`` estimates ``M_g``, averaged over
every learning pass so far. Then

    Q_g = f P_g + (1 - f) sqrt(M_g) / sum_h sqrt(M_h)

with ``f = guided_floor`` (default ppm_cl.constants.GUIDED_FLOOR): at least that fraction of the
photons, by power, whatever was learnt, so no light's weight exceeds ``1 / f`` and nothing it
lights (a sensor, a pixel the learning pass missed) is starved. Where nothing was learnt (no
photon near a hitpoint yet) Q stays P.

Direction bins (``guided_bins = n > 1``; docs/error-framework.md, "Emission direction bins"). Every
light's direction sampler maps two uniforms (u1, u2) to a direction (a point light's sphere, a spot's
cone, a luminaire's table, an area light's cosine lobe after its position's two): cl/photons.cl
warps that pair through a per-light piecewise-constant density on B = n x n cells of the unit square
(cell b with probability q_gb, then uniform within it: sampling.h ``warp_cells``) and the photon
weighs (1/B) / q_gb more. The map from the square to directions is the sampler's own, so the
direction's density becomes the native one times B q_gb wherever cell b maps, and the weight
undoes it exactly: unbiased for every light kind, with no per-kind pdf code, and B = 1 is the plain
sampler. (Bins in direction space would need each kind's pdf and its inverse; the primary square
is where every sampler is uniform.) Photon i of cell (g, b) is picked with the joint probability
pi_gb = Q_g q_gb and carries P_g / (B pi_gb), so the same argument as for the lights gives the
image's variance ``sum_gb M_gb / pi_gb``, least at pi_gb ~ sqrt(M_gb), and pi_gb S_gb estimates
M_gb. So, with the floor spread evenly over each light's cells,

    pi_gb = f P_g / B + (1 - f) sqrt(M_gb) / sum_hc sqrt(M_hc),   Q_g = sum_b pi_gb,   q_gb = pi_gb / Q_g

(the light shares now come from the cells' sums of roots, at least as good as the light-only rule,
which is this with one cell). No cell's weight exceeds 1 / f. Learning the (G, B) sums S_gb with
the light-only gather would take G B / 3 gathers; instead the learning pass tags each photon with
its cell (the flux's w) and one gather (cl/gather.cl ``guided_bins_gather``; GUIDED_BIN_CHUNK ids per
launch) sums per id, over the photons near each hitpoint, ``w_p W_p^2 / R_p^4 K^2 Phi_Y^2`` (here K^2
itself), in a private array per work-item: fixed order, no atomics, the items' sums added in float64
on the host: bit-reproducible. The cell weights are computed from the float32 CDF the device
samples with, so the weight is exactly 1/B over the probability actually used. With ``guided_bins
= 1`` nothing of this runs and the light-only path is bit-identical to before; with n > 1 a scene with
one light learns too (its cells).

Cost (``guided_cost``; docs/error-framework.md, "Emission cost"). The rule above minimises the
variance per photon emitted; a photon sent into nothing costs one ray segment, one sent at the
scene is traced through its bounces, stored, sorted and gathered. With a cost c_gb per photon of
cell (g, b) (light g with bins = 1) a pass takes time ~ sum pi_gb c_gb, and variance x time is
least at pi_gb ~ sqrt(M_gb / c_gb) (Cauchy-Schwarz), so the rule's roots become sqrt(M_gb / c_gb),
the floor unchanged. ``c_gb = 1 + GUIDED_COST_KAPPA s_gb``, s_gb the photons stored per photon
emitted in that cell, summed over the learning passes: the stored ones counted per (light, cell)
id on the device (cl/gather.cl ``guided_cell_counts``: integer atomics, so exact and reproducible),
the emitted ones N pi_gb (their expectation: each of the pass's N photons picks the cell with the
probability pi_gb). A cell never emitted from (pi = 0: a light of no power) has no cost measured
and gets c = 1.
"""
from __future__ import annotations

import numpy as np

from .constants import GUIDED_COST_KAPPA, GUIDED_GROUPS_PER_GATHER, GUIDED_RELATIVE_FLOOR
from .progressive import block_last_pass


class GuidedEmission:
    """The learnt light selection of one render: ``GuidedEmission(scene, floor, block_passes,
    relative, state=None, bins=1, cost=False)``; ``state`` from :meth:`arrays` (a checkpoint) continues it
    exactly; ``cost``: the cost-aware rule (``guided_cost``), each cell's root sqrt(M / c)."""

    def __init__(self, scene, floor: float, block_passes: int, relative: bool = False, state: dict | None = None,
                 bins: int = 1, cost: bool = False, kappa: float = GUIDED_COST_KAPPA):
        if not 0.0 < floor <= 1.0:
            raise ValueError(f"guided_floor = {floor}: must be in (0, 1]")
        self.bins = int(bins)                       # direction cells per axis (1: the light shares only)
        self.n_cells = self.bins ** 2
        self.floor, self.block_passes, self.relative = float(floor), int(block_passes), bool(relative)
        table, _, _ = scene.emitters()
        self.row_group = scene.emitter_lights()
        self.n_groups = len(scene.lights)
        power = np.asarray(table[:, 3, :3], np.float64).mean(axis=1)     # the rows' unfloored scalar power
        self.row_share = power / max(power.sum(), 1e-300)                 # picked by power: Scene.emitters' CDF
        self.share = np.bincount(self.row_group, weights=self.row_share, minlength=self.n_groups)
        # sum over learning passes of Q_g S_g (estimates of M_g); with bins (G, B): pi_gb S_gb
        self.m_shape = (self.n_groups,) if self.bins == 1 else (self.n_groups, self.n_cells)
        self.m_sum = np.zeros(self.m_shape)
        self.n_learn = 0
        self.cost, self.kappa = bool(cost), float(kappa)
        # guided_cost: sums over learning passes of the photons stored and (expected) emitted per cell
        self.stored_sum = np.zeros(self.m_shape)
        self.emitted_sum = np.zeros(self.m_shape)
        self.q = self.share.copy()
        self.q_bins = np.full((self.n_groups, self.n_cells), 1.0 / self.n_cells)   # q_gb: cells within light g
        if state:
            self.m_sum = np.asarray(state["m_sum"], np.float64).copy()
            self.n_learn = int(state["n_learn"])
            self.q = np.asarray(state["q"], np.float64).copy()
            if "q_bins" in state:
                self.q_bins = np.asarray(state["q_bins"], np.float64).copy()
            if "stored_sum" in state:
                self.stored_sum = np.asarray(state["stored_sum"], np.float64).reshape(self.m_shape).copy()
                self.emitted_sum = np.asarray(state["emitted_sum"], np.float64).reshape(self.m_shape).copy()
            if self.m_sum.shape != self.m_shape or self.q.shape != (self.n_groups,) \
                    or self.q_bins.shape != (self.n_groups, self.n_cells):
                raise ValueError(f"guided emission state of shape {self.m_sum.shape} (lights, cells); this render "
                                 f"has {self.m_shape}")

    @property
    def gather_chunks(self) -> int:
        """Learning gathers per learning pass (GUIDED_GROUPS_PER_GATHER groups each)."""
        return max(1, -(-self.n_groups // GUIDED_GROUPS_PER_GATHER))

    def arrays(self) -> dict:
        out = {"m_sum": self.m_sum, "n_learn": np.array(self.n_learn), "q": self.q}
        if self.bins > 1:
            out["q_bins"] = self.q_bins
        if self.cost:
            out["stored_sum"], out["emitted_sum"] = self.stored_sum, self.emitted_sum
        return out

    def learns_after(self, j: int) -> bool:
        """Whether pass ``j`` is the last of its block (its photons teach the next block's Q)."""
        return (self.n_groups > 1 or self.bins > 1) and block_last_pass(j, self.block_passes) == j

    # the distribution --------------------------------------------------------------------
    def costs(self, stored: np.ndarray | None = None, emitted: np.ndarray | None = None) -> np.ndarray:
        """c = 1 + kappa s per light (bins = 1) or (G, B) cell: s = ``stored / emitted`` (default:
        the sums learnt), the photons stored per photon emitted there; 1 where nothing was emitted
        (no cost measured) and everywhere without ``cost``."""
        stored = self.stored_sum if stored is None else np.asarray(stored, np.float64)
        emitted = self.emitted_sum if emitted is None else np.asarray(emitted, np.float64)
        if not self.cost:
            return np.ones(np.shape(stored))
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(emitted > 0, stored / emitted, 0.0)
        s = np.where(np.isfinite(s), np.maximum(s, 0.0), 0.0)
        return 1.0 + self.kappa * s

    def _roots(self, m: np.ndarray, c: np.ndarray | None) -> np.ndarray:
        """sqrt(M) (or with the cost, sqrt(M / c)): the rule's unnormalised shares."""
        m = np.maximum(m, 0.0)
        if self.cost:
            c = self.costs() if c is None else np.asarray(c, np.float64).reshape(m.shape)
            m = m / np.where(np.isfinite(c) & (c > 0), c, 1.0)      # no cost known: 1
        return np.sqrt(m)

    def probabilities(self, m: np.ndarray | None = None, c: np.ndarray | None = None) -> np.ndarray:
        """(G,) Q from the second moments ``m`` (default: the mean of those learnt) and, with
        ``cost``, the costs ``c`` (default: :meth:`costs`), with the floor."""
        m = self.m_sum / max(self.n_learn, 1) if m is None else np.asarray(m, np.float64)
        root = self._roots(m, c) * (self.share > 0)
        if not np.isfinite(root).all() or root.sum() <= 0:
            return self.share.copy()
        q = self.floor * self.share + (1.0 - self.floor) * root / root.sum()
        return q / q.sum()

    def joint(self, m: np.ndarray | None = None, c: np.ndarray | None = None) -> np.ndarray:
        """(G, B) pi_gb from the (G, B) second moments ``m`` (default: the mean of those learnt)
        and, with ``cost``, the (G, B) costs ``c`` (default: :meth:`costs`), with the floor f P_g / B
        in every cell; nothing learnt: P_g / B."""
        m = self.m_sum / max(self.n_learn, 1) if m is None else np.asarray(m, np.float64)
        m = m.reshape(self.n_groups, self.n_cells)
        even = np.repeat(self.share[:, None] / self.n_cells, self.n_cells, axis=1)
        root = self._roots(m, c) * (self.share > 0)[:, None]
        if not np.isfinite(root).all() or root.sum() <= 0:
            return even
        pi = self.floor * even + (1.0 - self.floor) * root / root.sum()
        return pi / pi.sum()

    def set_joint(self, pi: np.ndarray) -> None:
        """Q and q_gb from a joint (G, B) distribution (a learnt one, or a test's skewed one)."""
        pi = np.asarray(pi, np.float64).reshape(self.n_groups, self.n_cells)
        self.q = pi.sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            self.q_bins = np.where(self.q[:, None] > 0, pi / self.q[:, None], 1.0 / self.n_cells)

    def bin_tables(self, q_bins: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(cdf, weight), (G * B,) float32 each: per light its cells' CDF (last 1) and each cell's
        weight (1/B) / p_b, p_b the probability that float32 CDF gives (what the device samples)."""
        qb = self.q_bins if q_bins is None else np.asarray(q_bins, np.float64)
        qb = qb.reshape(self.n_groups, self.n_cells)
        cdf = np.cumsum(qb, axis=1) / np.maximum(qb.sum(axis=1, keepdims=True), 1e-300)
        cdf = cdf.astype(np.float32)
        cdf[:, -1] = 1.0
        p = np.diff(np.concatenate([np.zeros((self.n_groups, 1)), cdf.astype(np.float64)], axis=1), axis=1)
        with np.errstate(divide="ignore"):
            weight = np.where(p > 0, (1.0 / self.n_cells) / p, 0.0)
        return cdf.ravel(), weight.astype(np.float32).ravel()

    def tables(self, q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(cdf, weight) float32 per emitter row for group probabilities ``q`` (default: the
        current): row e of group g is picked with Q_g P_e / P_g and weighs P_g / Q_g."""
        q = self.q if q is None else np.asarray(q, np.float64)
        g = self.row_group
        with np.errstate(divide="ignore", invalid="ignore"):
            row_q = np.where(self.share[g] > 0, q[g] * self.row_share / self.share[g], 0.0)
            weight = np.where(q[g] > 0, self.share[g] / q[g], 0.0)
        cdf = np.cumsum(row_q) / max(row_q.sum(), 1e-300)
        if len(cdf):
            cdf[-1] = 1.0
        return cdf.astype(np.float32), weight.astype(np.float32)

    @property
    def max_weight(self) -> float:
        """The largest photon weight any block can have: 1 / floor (the photon bound's factor)."""
        return 1.0 / self.floor

    # learning ------------------------------------------------------------------------------
    def pixel_weights(self, radiance_y: np.ndarray) -> np.ndarray:
        """w_p: 1, or with ``relative`` 1 / max(L_p, GUIDED_RELATIVE_FLOOR * mean L)^2."""
        if not self.relative:
            return np.ones(len(radiance_y))
        L = np.asarray(radiance_y, np.float64)
        lo = GUIDED_RELATIVE_FLOOR * max(float(np.mean(np.abs(L))), 1e-300)
        return 1.0 / np.maximum(L, lo) ** 2

    def pixel_factors(self, eye_weight_y: np.ndarray, r2: np.ndarray, radiance_y: np.ndarray) -> np.ndarray:
        """(P,) w_p W_p^2 / R_p^4: each hitpoint's factor in S (the bins' learning gather's ``cw``)."""
        return self.pixel_weights(radiance_y) * np.asarray(eye_weight_y, np.float64) ** 2 \
            / np.maximum(np.asarray(r2, np.float64), 1e-300) ** 2

    def second_moments(self, sums: np.ndarray, eye_weight_y: np.ndarray, r2: np.ndarray,
                       radiance_y: np.ndarray) -> np.ndarray:
        """(G,) S_g from the learning gather's ``sums`` (P, G) (sum K Phi_Y^2 per hitpoint and group),
        the eye weights' luminance W_p, the radii^2 used and the current radiance."""
        w = self.pixel_weights(radiance_y) * np.asarray(eye_weight_y, np.float64) ** 2 / np.maximum(r2, 1e-300) ** 2
        return np.asarray(sums, np.float64).T @ w

    def current(self) -> np.ndarray:
        """The current selection per light (bins = 1) or the joint pi_gb = Q_g q_gb (bins > 1)."""
        return self.q[:, None] * self.q_bins if self.bins > 1 else self.q.copy()

    def learn(self, s: np.ndarray, stored: np.ndarray | None = None, n_photons: int = 0) -> np.ndarray:
        """Fold one learning pass's S_g (with bins: (G, B) S_gb; measured under the current Q and
        q_gb) in; sets and returns the next block's Q (and q_gb). With ``cost``, ``stored``: that
        pass's stored photons per light (or (light, cell) id) and ``n_photons`` its photons emitted,
        of which N pi_gb per cell on average."""
        s = np.asarray(s, np.float64)
        if self.cost and stored is not None and n_photons > 0:
            self.stored_sum += np.asarray(stored, np.float64).reshape(self.m_shape)
            self.emitted_sum += n_photons * self.current()
        if self.bins > 1:               # (G, B) S_gb under pi_gb = Q_g q_gb
            s = s.reshape(self.m_shape)
            if np.isfinite(s).all():
                self.m_sum += self.q[:, None] * self.q_bins * s
                self.n_learn += 1
            self.set_joint(self.joint())
            return self.q
        if np.isfinite(s).all():
            self.m_sum += self.q * s
            self.n_learn += 1
        self.q = self.probabilities()
        return self.q
