"""Allocation results with their diagnostics, the joint reaction force, and tables.

Joint reaction (MISSION.md (a)): ``F^j = F^e - sum_i F_i tau_i``, the force the femur exerts
on the tibia through contact and ligaments, in the tibia frame. Reported as

* ``compression``: ``-F^j_y`` (positive: the femur pushes the tibia distally);
* ``ap_shear``: ``F^j_x`` (positive: an anterior force on the tibia, the one that resists
  posterior tibial translation, mainly carried by the PCL);
* ``ml_shear``: ``F^j_z`` (positive: a lateral force on the (right) tibia).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from kneepin.muscles import MUSCLE_NAMES

REACTION_NAMES = ("compression", "ap_shear", "ml_shear")


def reaction_force(intersegmental_force_n: np.ndarray, directions: np.ndarray,
                   forces_n: np.ndarray) -> np.ndarray:
    """F^j = F^e - sum_i F_i tau_i [N], tibia frame, shape (3,)."""
    return intersegmental_force_n - directions @ forces_n


def decompose_reaction(reaction_in_tibia_n: np.ndarray) -> np.ndarray:
    """[compression, ap_shear, ml_shear] [N] from F^j in the tibia frame (see module doc)."""
    f = np.asarray(reaction_in_tibia_n, float)
    return np.array([-f[1], f[0], f[2]])


@dataclass(frozen=True)
class AllocationResult:
    """One solved sample, for one criterion and one kinematic model.

    Attributes:
        criterion: criterion name (J1...).
        planes: "3d" or "sagittal".
        forces_n: muscle forces in MUSCLE_NAMES order [N], (10,).
        activations: Hill activations (J4/J5) (10,), else None.
        objective: the criterion's value in its physical units.
        status: "solved"; "reserves" (solved with nonzero reserve torques: the muscles alone
            could not); "infeasible" (no reserves); or the solver's failure ("max_iter", ...).
        iterations: ProxSuite iterations (summed over SQP steps for J3).
        residual_nm: equilibrium (b) residual, generalized forces [N m], (3,); the rows not
            balanced (sagittal) are 0.
        reaction_n: joint reaction F^j in the tibia frame [N], (3,).
        reserve_nm: reserve-actuator torques [N m], (3,) (zero without reserves).
        shortfall_nm: for an infeasible sample, the part of the generalized knee torques
            that no muscle forces within bounds can balance (smallest in L1 norm) [N m].
        problem: the built problem, kept for inspection.
    """

    criterion: str
    planes: str
    forces_n: np.ndarray
    activations: np.ndarray | None
    objective: float
    status: str
    iterations: int
    residual_nm: np.ndarray
    reaction_n: np.ndarray
    reserve_nm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    shortfall_nm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    problem: object = None

    @property
    def found(self) -> bool:
        return self.status in ("solved", "reserves")

    @property
    def reaction_components_n(self) -> np.ndarray:
        """[compression, ap_shear, ml_shear] [N]."""
        return decompose_reaction(self.reaction_n)

    @property
    def antagonist_force_n(self) -> float:
        """Summed force of the antagonists [N]: the muscles whose flexion moment arm opposes
        the flexion torque the muscles must actively produce (flexors during an extension
        task; for the Hill criteria, the torque left after their passive tension)."""
        return float(self.forces_n[self._antagonists()].sum())

    @property
    def antagonist_active_force_n(self) -> float:
        """The antagonists' force less their passive (Hill) tension [N]."""
        active = self.forces_n - self.problem.offset_n
        return float(active[self._antagonists()].sum())

    def _antagonists(self) -> np.ndarray:
        # what the muscles must add to their passive tension (Hill criteria) decides which
        # direction is agonistic: flexion torque to produce, less the passive forces' torque
        arms = self.problem.moment_arms_m[0]
        required = self.problem.tau_nm[0] - arms @ self.problem.offset_n
        return np.sign(arms) == -np.sign(required)


@dataclass(frozen=True)
class TrialResult:
    """Results of a trial: per-sample results for each (criterion, planes)."""

    time_s: np.ndarray
    q: np.ndarray
    body_weight_n: float
    results: dict[tuple[str, str], list[AllocationResult]]
    extra_columns: dict[str, Sequence] = field(default_factory=dict)

    def forces_n(self, criterion: str, planes: str = "3d") -> np.ndarray:
        """Muscle forces (n_samples, 10) [N]."""
        return np.array([r.forces_n for r in self.results[(criterion, planes)]])

    def infeasible_samples(self) -> list[tuple[str, str, int, float, np.ndarray]]:
        """(criterion, planes, sample index, time, shortfall) of every unsolved sample."""
        out = []
        for (criterion, planes), rows in self.results.items():
            for i, r in enumerate(rows):
                if not r.found:
                    out.append((criterion, planes, i, float(self.time_s[i]), r.shortfall_nm))
        return out

    def to_dataframe(self):
        """One row per sample, criterion and planes (columns: see the README)."""
        import pandas as pd

        bw = self.body_weight_n
        frames = []
        for (criterion, planes), rows in self.results.items():
            forces = np.array([r.forces_n for r in rows])
            reactions = np.array([r.reaction_components_n for r in rows])
            table = {"time_s": self.time_s,
                     "flexion_deg": np.rad2deg(self.q[:, 0]),
                     "varus_deg": np.rad2deg(self.q[:, 1]),
                     "rotation_deg": np.rad2deg(self.q[:, 2]),
                     "criterion": criterion, "planes": planes}
            for k, v in self.extra_columns.items():
                table[k] = list(v)
            for i, name in enumerate(MUSCLE_NAMES):
                table[name] = forces[:, i]
            for i, name in enumerate(MUSCLE_NAMES):
                table[f"{name}_BW"] = forces[:, i] / bw
            for i, name in enumerate(REACTION_NAMES):
                table[f"{name}_N"] = reactions[:, i]
            for i, name in enumerate(REACTION_NAMES):
                table[f"{name}_BW"] = reactions[:, i] / bw
            antagonist = np.array([r.antagonist_force_n for r in rows])
            table["antagonist_N"] = antagonist
            table["antagonist_BW"] = antagonist / bw
            table["antagonist_active_N"] = [r.antagonist_active_force_n for r in rows]
            wrench_force = np.array([r.problem.wrench.force_in_tibia_n for r in rows])
            wrench_moment = np.array([r.problem.wrench.moment_in_tibia_nm for r in rows])
            for i, axis in enumerate("xyz"):
                table[f"intersegmental_force_{axis}_N"] = wrench_force[:, i]
            for i, axis in enumerate("xyz"):
                table[f"intersegmental_moment_{axis}_Nm"] = wrench_moment[:, i]
            tau = np.array([r.problem.tau_nm for r in rows])
            for i, axis in enumerate(("flexion", "varus", "rotation")):
                table[f"tau_{axis}_Nm"] = tau[:, i]
            table["status"] = [r.status for r in rows]
            table["iterations"] = [r.iterations for r in rows]
            table["residual_Nm"] = [float(np.max(np.abs(r.residual_nm))) for r in rows]
            table["objective"] = [r.objective for r in rows]
            reserves = np.array([r.reserve_nm for r in rows])
            shortfalls = np.array([r.shortfall_nm for r in rows])
            for i, axis in enumerate(("flexion", "varus", "rotation")):
                table[f"reserve_{axis}_Nm"] = reserves[:, i]
            for i, axis in enumerate(("flexion", "varus", "rotation")):
                table[f"shortfall_{axis}_Nm"] = shortfalls[:, i]
            frames.append(pd.DataFrame(table))
        return pd.concat(frames, ignore_index=True)
