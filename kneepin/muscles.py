"""Muscle table and muscle geometry: path lengths, lengthening speeds, lines at the knee.

The ten muscle lines are :data:`MUSCLE_NAMES`. Nine are straight-line paths through their
Gait2392 path points (origin, via points, insertion); the segment that crosses the knee (last
point on the pelvis/femur to the next point on the tibia/foot) gives the unit vector
``tau_i`` (from the tibial point toward the femoral point) and the tibial point ``r_i``
(relative to the knee centre). QUAD is one line along the patellar tendon: from the tibial
tuberosity, at the van Eijden et al. (1985) angle to the tibial long axis; its four heads
(RF, VM, VI, VL) keep their own Gait2392 paths, whose lengths and speeds feed the Hill model.

Equilibrium (b) is written in the three **generalized forces of the knee joint** (the joint
coordinate system's flexion, varus and internal-rotation axes, all through the knee centre):
``moment_arms[k, i] = axis_k . (r_i x tau_i)``, which for a path muscle equals
``-dL_i/dq_k``. Because the three axes are independent (varus is never +-90 deg), balancing
these three generalized forces is the same as balancing the three orthogonal tibia-frame
components ``r_i x tau_i`` (:attr:`MuscleGeometry.moments_in_tibia`): the two are related by
the invertible matrix :attr:`MuscleGeometry.axes_in_tibia`.

Sign: a positive moment arm means the muscle's tension drives the coordinate positive
(flexors have positive flexion moment arms).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator

from kneepin.exceptions import FrameNotFound, ModelFileError, UnknownName
from kneepin.model import KneeModel

MUSCLE_NAMES = ("QUAD", "TFL", "SAR", "GRA", "SM", "ST", "BFLH", "BFSH", "GASM", "GASL")
QUAD_HEAD_NAMES = ("RF", "VM", "VI", "VL")
PROXIMAL_BODIES = ("pelvis", "femur")
DISTAL_BODIES = ("tibia", "foot")
ACTIVE_RANGE_TOLERANCE_RAD = 1e-5  # as OpenSim applies to ConditionalPathPoints
# Maximum muscle stress sigma [Pa]: 61 N/cm^2, the specific tension that relates Gait2392's
# maximum isometric forces to its PCSA (Delp 1990 model, as shipped by OpenSim), inside the
# reported range 0.39-1.37 MPa (see urdf/README.md). With it, sigma * PCSA = F0 of Gait2392.
DEFAULT_MAX_STRESS_PA = 0.61e6


@dataclass(frozen=True)
class PathPoint:
    """One muscle path point: its URDF frame and when it is part of the path."""

    frame: str
    body: str
    active_flexion_rad: tuple[float, float] | None  # None: always in the path
    moving: bool  # position in the tibia varies with flexion (moving_points.csv)

    def is_active(self, flexion_rad: float) -> bool:
        if self.active_flexion_rad is None:
            return True
        lo, hi = self.active_flexion_rad
        return lo - ACTIVE_RANGE_TOLERANCE_RAD <= flexion_rad <= hi + ACTIVE_RANGE_TOLERANCE_RAD


@dataclass(frozen=True)
class MuscleParameters:
    """Parameters of one muscle line or quadriceps head (Gait2392, Delp 1990).

    Hill-type fields are NaN for QUAD, whose heads carry them.
    """

    name: str
    kind: str  # "line" or "head"
    max_isometric_force_n: float
    optimal_fiber_length_m: float
    tendon_slack_length_m: float
    pennation_at_optimal_rad: float
    max_contraction_velocity_lopt_per_s: float
    pcsa_m2: float


@dataclass(frozen=True)
class MuscleGeometry:
    """Muscle geometry at one configuration q. Vectors in the tibia frame.

    Attributes:
        q: the configuration [rad], shape (3,).
        tibial_points: r_i, tibial point of each line relative to the knee centre [m], (3, 10).
        directions: tau_i, unit vector from the tibial toward the femoral point, (3, 10).
        moments_in_tibia: r_i x tau_i, tibia-frame components [m], (3, 10).
        axes_in_tibia: rows are the flexion, varus and rotation joint axes, (3, 3).
        moment_arms: generalized moment arms ``axes_in_tibia @ moments_in_tibia`` [m],
            (3, 10): rows flexion, varus, rotation; the matrix of equilibrium (b).
        path_lengths: path length of each line [m], (10,); NaN for QUAD (see heads).
        path_moment_arms: -dL/dq of each path [m], (3, 10); NaN for QUAD.
        head_lengths: quadriceps heads' path lengths [m], (4,).
        head_moment_arms: -dL/dq of the heads [m], (3, 4).
    """

    q: np.ndarray
    tibial_points: np.ndarray
    directions: np.ndarray
    moments_in_tibia: np.ndarray
    axes_in_tibia: np.ndarray
    moment_arms: np.ndarray
    path_lengths: np.ndarray
    path_moment_arms: np.ndarray
    head_lengths: np.ndarray
    head_moment_arms: np.ndarray

    def lengthening_speeds(self, v: np.ndarray) -> np.ndarray:
        """Lengthening speed of each line's path [m/s], (10,), for joint velocity v [rad/s]."""
        return -self.path_moment_arms.T @ np.asarray(v, float)

    def head_lengthening_speeds(self, v: np.ndarray) -> np.ndarray:
        """Lengthening speed of each quadriceps head [m/s], (4,)."""
        return -self.head_moment_arms.T @ np.asarray(v, float)


def _read_table(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        raise ModelFileError(f"muscle table not found: {path}")
    with path.open() as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def _skew(x: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


class MuscleSet:
    """The muscle table bound to a knee model: computes :class:`MuscleGeometry`.

    Args:
        knee: the knee model whose frames carry the path points.
        folder: the folder of ``muscle_paths.csv``, ``muscle_parameters.csv``,
            ``moving_points.csv`` and ``patellar_tendon.csv`` (default: the folder of the
            knee's URDF, so that another subject's model brings its own tables).

    Raises:
        ModelFileError: a table is missing or inconsistent.
        FrameNotFound: a path point's frame is not in the URDF (the error lists the frames).
    """

    def __init__(self, knee: KneeModel, folder: str | Path | None = None) -> None:
        folder = Path(folder) if folder is not None else knee.urdf_path.parent
        self.knee = knee
        self.parameters = self._read_parameters(folder / "muscle_parameters.csv")
        self.paths = self._read_paths(folder / "muscle_paths.csv")
        self._frame_ids = {p.frame: self._frame_id(p) for pts in self.paths.values() for p in pts}
        self._moving = self._read_moving(folder / "moving_points.csv")
        tendon = _read_table(folder / "patellar_tendon.csv")
        self._tendon_angle = PchipInterpolator(
            [float(r["flexion_rad"]) for r in tendon],
            [float(r["tendon_angle_rad"]) for r in tendon], extrapolate=True)

    # ------------------------------------------------------------------ reading
    @staticmethod
    def _read_parameters(path: Path) -> dict[str, MuscleParameters]:
        out = {}
        for r in _read_table(path):
            def num(key: str, row: dict[str, str] = r) -> float:
                return float(row[key]) if row.get(key) else float("nan")
            out[r["muscle"]] = MuscleParameters(
                r["muscle"], r["kind"], num("max_isometric_force_n"),
                num("optimal_fiber_length_m"), num("tendon_slack_length_m"),
                num("pennation_at_optimal_rad"), num("max_contraction_velocity_lopt_per_s"),
                num("pcsa_m2"))
        missing = [m for m in MUSCLE_NAMES + QUAD_HEAD_NAMES if m not in out]
        if missing:
            raise ModelFileError(f"{path} lacks the muscles {', '.join(missing)}")
        bad = [m for m, p in out.items() if not p.pcsa_m2 > 0 or not p.max_isometric_force_n > 0]
        if bad:
            raise ModelFileError(f"{path}: pcsa_m2 and max_isometric_force_n must be > 0 "
                                 f"(bad rows: {', '.join(bad)})")
        return out

    @staticmethod
    def _read_paths(path: Path) -> dict[str, list[PathPoint]]:
        paths: dict[str, list[PathPoint]] = {}
        for r in sorted(_read_table(path), key=lambda r: (r["muscle"], int(r["point"]))):
            if r["body"] not in PROXIMAL_BODIES + DISTAL_BODIES:
                raise ModelFileError(f"{path}: body '{r['body']}' of {r['frame']} is not one "
                                     f"of {', '.join(PROXIMAL_BODIES + DISTAL_BODIES)}")
            active = None
            if r["active_min_flexion_rad"]:
                active = (float(r["active_min_flexion_rad"]), float(r["active_max_flexion_rad"]))
            paths.setdefault(r["muscle"], []).append(
                PathPoint(r["frame"], r["body"], active, r["moving"] == "1"))
        missing = [m for m in MUSCLE_NAMES + QUAD_HEAD_NAMES if m not in paths]
        if missing:
            raise ModelFileError(f"{path} has no path points for {', '.join(missing)}")
        return paths

    def _read_moving(self, path: Path) -> dict[str, CubicSpline]:
        rows: dict[str, list[list[float]]] = {}
        for r in _read_table(path):
            rows.setdefault(r["frame"], []).append(
                [float(r["flexion_rad"]), float(r["x_m"]), float(r["y_m"]), float(r["z_m"])])
        moving = {p.frame for pts in self.paths.values() for p in pts if p.moving}
        if moving - set(rows):
            raise ModelFileError(f"{path} lacks the moving points {sorted(moving - set(rows))}")
        return {f: CubicSpline(np.array(v)[:, 0], np.array(v)[:, 1:], axis=0)
                for f, v in rows.items()}

    def _frame_id(self, point: PathPoint) -> int:
        model = self.knee.model
        if not model.existFrame(point.frame):
            raise FrameNotFound(point.frame, self.knee.frame_names)
        frame_id = model.getFrameId(point.frame)
        on_tibia = model.frames[frame_id].parentJoint == self.knee.joint_ids[2]
        if on_tibia != (point.body in DISTAL_BODIES):
            raise ModelFileError(f"frame '{point.frame}' is said to be on the {point.body} but "
                                 f"the URDF attaches it to the "
                                 f"{'tibia' if on_tibia else 'femur side'}")
        return frame_id

    # ------------------------------------------------------------------ lookup
    def index(self, name: str) -> int:
        """Column of a muscle line in the (3, 10) arrays."""
        if name not in MUSCLE_NAMES:
            raise UnknownName("muscle", name, list(MUSCLE_NAMES))
        return MUSCLE_NAMES.index(name)

    def pcsa_m2(self) -> np.ndarray:
        """A_i of the ten lines [m^2], (10,)."""
        return np.array([self.parameters[m].pcsa_m2 for m in MUSCLE_NAMES])

    def tendon_angle_rad(self, flexion_rad: float) -> float:
        """Patellar tendon angle to the tibial long axis (positive anterior) [rad]."""
        return float(self._tendon_angle(flexion_rad))

    def moving_point_in_tibia(self, frame: str, flexion_rad: float) -> np.ndarray:
        """Position of a moving path point at a flexion, in the tibia frame [m], shape (3,).

        Args:
            frame: the point's frame (a path point with ``moving`` set).
            flexion_rad: knee flexion [rad].
        """
        return self._moving[frame](flexion_rad)

    # ------------------------------------------------------------------ geometry
    def geometry(self, q: np.ndarray) -> MuscleGeometry:
        """Muscle geometry at q = [flexion, varus, rotation] [rad].

        Raises:
            InputError: q of the wrong shape or not finite.
            JointLimitError: q outside the joint limits.
        """
        knee = self.knee
        q = knee.check_q(q)
        import pinocchio as pin

        jac = pin.computeFrameJacobian(knee.model, knee.data, q, knee.tibia_frame_id,
                                       pin.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacements(knee.model, knee.data)
        tibia = knee.data.oMf[knee.tibia_frame_id]
        rotation, centre = tibia.rotation, tibia.translation
        axes_world = jac[3:, :]  # columns: unit joint axes, all through the knee centre
        n = len(MUSCLE_NAMES)
        points, directions = np.zeros((3, n)), np.zeros((3, n))
        lengths, path_arms = np.full(n, np.nan), np.full((3, n), np.nan)
        for i, name in enumerate(MUSCLE_NAMES[1:], start=1):
            lengths[i], path_arms[:, i], r_w, tau_w = self._path(name, q, axes_world)
            points[:, i] = rotation.T @ (r_w - centre)
            directions[:, i] = rotation.T @ tau_w
        points[:, 0] = self._tibia_position(self.paths["QUAD"][0].frame)  # the tuberosity
        beta = self.tendon_angle_rad(q[0])
        directions[:, 0] = [np.sin(beta), np.cos(beta), 0.0]
        head = [self._path(h, q, axes_world)[:2] for h in QUAD_HEAD_NAMES]
        moments = np.cross(points.T, directions.T).T
        axes_in_tibia = (rotation.T @ axes_world).T
        return MuscleGeometry(
            q=q, tibial_points=points, directions=directions, moments_in_tibia=moments,
            axes_in_tibia=axes_in_tibia, moment_arms=axes_in_tibia @ moments,
            path_lengths=lengths, path_moment_arms=path_arms,
            head_lengths=np.array([h[0] for h in head]),
            head_moment_arms=np.array([h[1] for h in head]).T)

    def _tibia_position(self, frame: str) -> np.ndarray:
        return self.knee.model.frames[self._frame_ids[frame]].placement.translation.copy()

    def path_points(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Active path points of the nine path lines and the four quadriceps heads at q, in the
        pelvis (world) frame [m]: {name: (n_points, 3)} (QUAD, a tendon line, is not a path).

        Raises:
            InputError, JointLimitError: as :meth:`geometry`.
        """
        import pinocchio as pin

        q = self.knee.check_q(q)
        pin.framesForwardKinematics(self.knee.model, self.knee.data, q)
        return {name: np.array(self._positions(
                    [p for p in self.paths[name] if p.is_active(q[0])], q[0]))
                for name in MUSCLE_NAMES[1:] + QUAD_HEAD_NAMES}

    def _positions(self, points: list[PathPoint], flexion_rad: float) -> list[np.ndarray]:
        """Pelvis-frame positions of path points, from the knee data's current placements."""
        data = self.knee.data
        tibia = data.oMf[self.knee.tibia_frame_id]
        return [tibia.act(self.moving_point_in_tibia(p.frame, flexion_rad)) if p.moving
                else data.oMf[self._frame_ids[p.frame]].translation.copy() for p in points]

    def _path(self, name: str, q: np.ndarray, axes_world: np.ndarray):
        """Length, -dL/dq, and the knee-crossing segment (tibial point, tau) in world axes."""
        tibia = self.knee.data.oMf[self.knee.tibia_frame_id]
        active = [p for p in self.paths[name] if p.is_active(q[0])]
        positions, jacobians = self._positions(active, q[0]), []
        for p, pos in zip(active, positions):
            jac = np.zeros((3, 3))
            if p.body in DISTAL_BODIES:
                jac = -_skew(pos - tibia.translation) @ axes_world  # d(pos)/dq = w_k x (p - c)
                if p.moving:
                    jac[:, 0] += tibia.rotation @ self._moving[p.frame](q[0], 1)
            jacobians.append(jac)
        length, d_length = 0.0, np.zeros(3)
        crossing = None
        for j in range(len(active) - 1):
            seg = positions[j + 1] - positions[j]
            seg_length = float(np.linalg.norm(seg))
            length += seg_length
            d_length += (seg / seg_length) @ (jacobians[j + 1] - jacobians[j])
            if crossing is None and active[j].body in PROXIMAL_BODIES \
                    and active[j + 1].body in DISTAL_BODIES:
                crossing = (positions[j + 1], -seg / seg_length)
        if crossing is None:
            raise ModelFileError(f"the path of {name} does not cross the knee at flexion "
                                 f"{np.rad2deg(q[0]):.1f} deg")
        return length, -d_length, crossing[0], crossing[1]
