"""Forward kinematics of the knee's revolute chain for many configurations at once.

The reduced model (hip locked) is three revolute joints in series. Joint j's placement in
the pelvis frame is ``M_j = M_{j-1} * jointPlacement_j * Rot(axis_j, q_j)``; with the
constant placements and axes read once from the Pinocchio model, Rodrigues' formula gives
every sample's tibia placement and joint axes in one compiled loop
(:func:`kneepin.model.kernels.chain_batch`; the same numbers as Pinocchio's, to round-off:
tests/test_geometry.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from kneepin.model.knee import KneeModel


class RevoluteChain:
    """Constant placements and axes of the knee joints, and a vectorized forward kinematics.

    Args:
        knee: the knee model; every joint must be a 1-DoF revolute joint.

    Attributes:
        supported: False if a joint is not revolute (then use Pinocchio per sample).
    """

    def __init__(self, knee: KneeModel) -> None:
        model = knee.model
        self.rotations, self.translations, self.axes = [], [], []
        self.supported = True
        for j in knee.joint_ids:
            joint = model.joints[j]
            if model.parents[j] != j - 1 or joint.nq != 1 or joint.nv != 1:
                self.supported = False
                return
            jdata = joint.createData()
            probe = np.zeros(model.nq)
            probe[joint.idx_q] = 0.3
            joint.calc(jdata, probe)
            motion = np.asarray(jdata.S).reshape(6)
            axis = motion[3:]
            rotated = pin.AngleAxis(0.3, axis / np.linalg.norm(axis)).matrix()
            if np.any(np.abs(motion[:3]) > 1e-15) or abs(np.linalg.norm(axis) - 1) > 1e-12 \
                    or np.max(np.abs(jdata.M.rotation - rotated)) > 1e-12 \
                    or np.any(np.abs(jdata.M.translation) > 1e-15):
                self.supported = False
                return
            placement = model.jointPlacements[j]
            self.rotations.append(placement.rotation.copy())
            self.translations.append(placement.translation.copy())
            self.axes.append(axis.copy())
        frame = model.frames[knee.tibia_frame_id].placement
        self.frame_rotation = frame.rotation.copy()
        self.frame_translation = frame.translation.copy()
        self._stacked_rotations = np.array(self.rotations)  # the compiled loop's (k, 3, 3)
        self._stacked_translations = np.array(self.translations)
        self._stacked_axes = np.array(self.axes)

    def tibia(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tibia frame placement and joint axes at N configurations.

        Args:
            q: configurations [rad], (N, 3).

        Returns:
            rotation (N, 3, 3) and origin (N, 3) [m] of the tibia frame in the pelvis frame,
            and the flexion, varus, rotation axes as rows in the tibia frame, (N, 3, 3).
        """
        from kneepin.model.kernels import chain_batch

        return chain_batch(np.ascontiguousarray(q, float), self._stacked_rotations,
                           self._stacked_translations, self._stacked_axes,
                           self.frame_rotation, self.frame_translation)
