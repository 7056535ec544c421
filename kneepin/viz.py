"""Meshcat scene of the knee: bones, muscles coloured by force, joint reaction and moment.

What is drawn (meshcat is used only in this module):

* bones: the URDF meshes, placed by Pinocchio's :class:`~pinocchio.visualize.MeshcatVisualizer`;
* muscles: one node per muscle line (:data:`~kneepin.muscles.MUSCLE_NAMES`), a chain of
  cylinders through the path points active at the current flexion; QUAD is drawn for
  :data:`QUAD_DRAWN_LENGTH_M` from the tibial tuberosity along the patellar tendon. Colour and
  radius are linear in the force: :data:`COLD_RGB` and :data:`MIN_RADIUS_M` at 0 N,
  :data:`HOT_RGB` and :data:`MAX_RADIUS_M` at ``max_force_n`` (forces outside [0, max] are
  clipped). (WebGL draws lines one pixel wide, hence cylinders.)
* two arrows from the knee centre (tibia frame origin): the joint reaction force (black, one
  head, ``force_scale_n_per_m`` newtons per metre of arrow) and the intersegmental moment
  (green, two heads, ``moment_scale_nm_per_m`` newton-metres per metre).
* an overlay facing the camera: the legend (colour bar, both arrow scales), the criterion
  label above each knee and the time and flexion of the sample. The legend's numbers are also
  the ``userData`` property of the ``/meshcat/overlay/legend`` node.

The display maps the pelvis frame (x anterior, y superior, z lateral) to meshcat's z-up world
with the knee centre at the origin; the camera looks at the lateral side of the right knee.
A :class:`KneeScene` keeps every command it sends, as meshcat's server does, so the scene can be
inspected (:meth:`KneeScene.describe`) and exported as one HTML file (:meth:`KneeScene.export_html`)
without a server; :meth:`KneeScene.start_server` and :meth:`KneeScene.connect` mirror it live.
"""

from __future__ import annotations

import base64
import html
import importlib.resources
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import umsgpack
import zmq

from kneepin.exceptions import InputError, KneepinError
from kneepin.model import KneeModel
from kneepin.muscles import MUSCLE_NAMES, MuscleSet

with warnings.catch_warnings():  # meshcat's server imports zmq.eventloop.ioloop (deprecated)
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as mg
    from meshcat.animation import Animation, AnimationClip, AnimationTrack
    from meshcat.path import Path as MeshcatPath
    from pinocchio.visualize import MeshcatVisualizer

COLD_RGB = (0.15, 0.35, 0.95)  # colour of a muscle at 0 N
HOT_RGB = (0.90, 0.05, 0.05)  # colour at max_force_n and above
MIN_RADIUS_M = 0.0015  # [m] muscle radius at 0 N
MAX_RADIUS_M = 0.006  # [m] at max_force_n
QUAD_DRAWN_LENGTH_M = 0.05  # [m]
REACTION_RGB = (0.1, 0.1, 0.1)
MOMENT_RGB = (0.1, 0.6, 0.25)
DEFAULT_FORCE_SCALE_N_PER_M = 5000.0  # 1 cm of arrow = 50 N
DEFAULT_MOMENT_SCALE_NM_PER_M = 1000.0  # 1 cm of arrow = 10 N m
MAX_FRAME_LABELS = 100  # time/flexion texts of an animation; longer trials update less often
SERVER_TIMEOUT_S = 5.0
# pelvis (x anterior, y superior, z lateral) -> meshcat world (z up; lateral is -y)
PELVIS_TO_DISPLAY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_VIEW_DIRECTION = np.array([0.35, -1.0, 0.3])  # from the knee toward the camera (display)
_FOV_RAD = np.deg2rad(75.0)  # meshcat's default camera
_SCREEN_PX = (1024, 768)  # the overlay is laid out for this window (1 canvas px = 1 screen px)
_ARROW_SHAFT_RADIUS_M, _ARROW_HEAD_RADIUS_M, _ARROW_HEAD_LENGTH_M = 0.003, 0.008, 0.02


@dataclass(frozen=True)
class TrialLoads:
    """The loads of one criterion over a trial, as :meth:`KneeScene.compare` draws them.

    Attributes:
        label: name shown above the knee (e.g. the criterion).
        muscle_forces_n: muscle forces [N], shape (n, 10), columns in MUSCLE_NAMES order.
        reaction_force_in_tibia_n: joint reaction force on the tibia, tibia frame [N], (n, 3).
        knee_moment_in_tibia_nm: intersegmental moment, tibia frame [N m], (n, 3).
    """

    label: str
    muscle_forces_n: np.ndarray
    reaction_force_in_tibia_n: np.ndarray
    knee_moment_in_tibia_nm: np.ndarray


def force_rgb(force_n: np.ndarray, max_force_n: float) -> np.ndarray:
    """Colour of muscle forces: linear from COLD_RGB at 0 N to HOT_RGB at max_force_n.

    Returns:
        RGB in [0, 1], shape ``force_n.shape + (3,)``.
    """
    s = np.clip(np.asarray(force_n, float) / max_force_n, 0.0, 1.0)[..., None]
    return (1.0 - s) * np.array(COLD_RGB) + s * np.array(HOT_RGB)


def force_radius_m(force_n: np.ndarray, max_force_n: float) -> np.ndarray:
    """Drawn muscle radius [m]: linear from MIN_RADIUS_M at 0 N to MAX_RADIUS_M at max."""
    s = np.clip(np.asarray(force_n, float) / max_force_n, 0.0, 1.0)
    return MIN_RADIUS_M + s * (MAX_RADIUS_M - MIN_RADIUS_M)


def muscle_path_points(muscles: MuscleSet, q: np.ndarray,
                       data: pin.Data | None = None) -> dict[str, np.ndarray]:
    """Points of each drawn muscle line at q, in the pelvis (world) frame [m].

    Args:
        muscles: the muscle set.
        q: knee configuration [rad], shape (3,).
        data: Pinocchio data to use (default: a new one).

    Returns:
        For each name of MUSCLE_NAMES, its active path points in order, shape (k, 3); for
        QUAD the tibial tuberosity and a point QUAD_DRAWN_LENGTH_M along the tendon.

    Raises:
        InputError, JointLimitError: q is not a valid configuration.
    """
    knee = muscles.knee
    geometry = muscles.geometry(q)  # validates q
    data = knee.model.createData() if data is None else data
    pin.framesForwardKinematics(knee.model, data, geometry.q)
    tibia = data.oMf[knee.tibia_frame_id]
    flexion = float(geometry.q[0])
    out = {}
    for name in MUSCLE_NAMES[1:]:
        points = []
        for p in muscles.paths[name]:
            if not p.is_active(flexion):
                continue
            if p.moving:  # tibia-frame position varies with flexion
                points.append(tibia.act(np.asarray(muscles._moving[p.frame](flexion), float)))
            else:
                points.append(data.oMf[knee.model.getFrameId(p.frame)].translation.copy())
        out[name] = np.array(points)
    tuberosity = tibia.act(geometry.tibial_points[:, 0])
    tendon = tibia.rotation @ geometry.directions[:, 0]
    out[MUSCLE_NAMES[0]] = np.array([tuberosity, tuberosity + QUAD_DRAWN_LENGTH_M * tendon])
    return {name: out[name] for name in MUSCLE_NAMES}


# --------------------------------------------------------------------------- meshcat pieces
class _Plane(mg.Geometry):
    def __init__(self, width: float, height: float) -> None:
        super().__init__()
        self.width, self.height = width, height

    def lower(self, object_data: Any) -> dict[str, Any]:
        return {"uuid": self.uuid, "type": "PlaneGeometry", "width": self.width,
                "height": self.height, "widthSegments": 1, "heightSegments": 1}


class _TextTexture(mg.Texture):
    """Text drawn by the viewer on a 256 x 256 px canvas (meshcat's ``_text`` texture)."""

    def __init__(self, text: str, font_size_px: int) -> None:
        super().__init__()
        self.text, self.font_size_px = text, font_size_px

    def lower(self, object_data: Any) -> dict[str, Any]:
        return {"uuid": self.uuid, "type": "_text", "text": self.text,
                "font_size": self.font_size_px, "font_face": "sans-serif"}


def _text(text: str, font_size_px: int = 20) -> mg.Mesh:
    material = mg.MeshBasicMaterial(map=_TextTexture(text, font_size_px), transparent=True,
                                    alphaTest=0.1, depthTest=False)
    return mg.Mesh(_Plane(256.0, 256.0), material)


def _flat(rgb: Sequence[float]) -> mg.MeshBasicMaterial:
    return mg.MeshBasicMaterial(color=_hex(rgb), transparent=True, depthTest=False)


def _hex(rgb: Sequence[float]) -> int:
    r, g, b = (int(round(255 * float(c))) for c in rgb)
    return (r << 16) + (g << 8) + b


def _cylinder(radius: float, height: float, radius_top: float | None = None) -> mg.Cylinder:
    cylinder = mg.Cylinder(height, radiusTop=radius if radius_top is None else radius_top,
                           radiusBottom=radius)
    cylinder.radialSegments = 16
    return cylinder


@dataclass
class _Pose:
    """Placement of a scene node in its parent: ``position + rotation @ diag(scale)``."""

    position: np.ndarray
    rotation: np.ndarray
    scale: np.ndarray
    visible: bool = True
    rgb: np.ndarray | None = None  # colour of the node's mesh, if it changes

    def matrix(self) -> np.ndarray:
        out = np.eye(4)
        out[:3, :3] = self.rotation * self.scale
        out[:3, 3] = self.position
        return out


def _pack(command: dict) -> bytes:
    """msgpack bytes of a command, floats in single precision (what three.js keeps)."""
    return umsgpack.packb(command, force_float_precision="single")


def _y_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +y (the axis of meshcat's cylinders) to a unit direction."""
    return pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), direction).matrix()


class _Node:
    __slots__ = ("children", "object", "transform", "properties", "animation")

    def __init__(self) -> None:
        self.children: dict[str, _Node] = {}
        self.object: dict | None = None
        self.transform: dict | None = None
        self.properties: dict[str, dict] = {}
        self.animation: dict | None = None

    def walk(self, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], _Node]]:
        yield path, self
        for name, child in self.children.items():
            yield from child.walk(path + (name,))


class _LiveLink:
    """The zmq REQ socket to a meshcat server, with timeouts (meshcat's has none)."""

    def __init__(self, zmq_url: str, web_url: str | None = None) -> None:
        self.zmq_url = zmq_url
        self._socket = self._connect()
        if web_url is None:
            web_url = self._request([b"url"]).decode()
            # as meshcat's ViewerWindow: reconnect after asking for the url
            self._socket.close(linger=0)
            self._socket = self._connect()
        self.web_url = web_url

    def _connect(self) -> zmq.Socket:
        socket = zmq.Context.instance().socket(zmq.REQ)
        for option in (zmq.RCVTIMEO, zmq.SNDTIMEO):
            socket.setsockopt(option, int(SERVER_TIMEOUT_S * 1000))
        socket.setsockopt(zmq.LINGER, 0)
        socket.connect(self.zmq_url)
        return socket

    def _request(self, frames: list[bytes]) -> bytes:
        try:
            self._socket.send_multipart(frames)
            return self._socket.recv()
        except zmq.Again as err:
            raise KneepinError(f"no meshcat server answered at {self.zmq_url} within "
                               f"{SERVER_TIMEOUT_S:g} s (start one with `meshcat-server`)") from err

    def send(self, command: dict) -> None:
        self._request([command["type"].encode(), command["path"].encode(),
                       _pack(command)])

    def close(self) -> None:
        self._socket.close(linger=0)


class _Recorder:
    """A meshcat window that keeps the scene tree (as meshcat's server does) and forwards
    every command to a live server when one is attached."""

    def __init__(self) -> None:
        self.root = _Node()
        self.live: _LiveLink | None = None

    def send(self, command: Any) -> None:
        data = command.lower()
        self.store(data)
        if self.live is not None:
            self.live.send(data)

    def store(self, data: dict) -> None:
        path = [p for p in data["path"].split("/") if p]
        if data["type"] == "delete":
            if not path:
                self.root = _Node()
                return
            parent = self.root
            for name in path[:-1]:
                parent = parent.children.setdefault(name, _Node())
            parent.children.pop(path[-1], None)
            return
        node = self.root
        for name in path:
            node = node.children.setdefault(name, _Node())
        if data["type"] == "set_object":
            node.object, node.properties = data, {}
        elif data["type"] == "set_transform":
            node.transform = data
        elif data["type"] == "set_property":
            node.properties[data["property"]] = data
        elif data["type"] == "set_animation":
            node.animation = data

    def commands(self) -> list[dict]:
        """The scene as commands: objects, properties, transforms; animations last."""
        nodes = [node for _, node in self.root.walk()]
        out = []
        for node in nodes:
            out += [c for c in (node.object, *node.properties.values(), node.transform) if c]
        return out + [node.animation for node in nodes if node.animation is not None]


class _SetRawProperty:
    """meshcat's SetProperty without lower-casing the key (three.js' ``userData``)."""

    def __init__(self, path: str, key: str, value: Any) -> None:
        self.path, self.key, self.value = path, key, value

    def lower(self) -> dict[str, Any]:
        return {"type": "set_property", "path": self.path, "property": self.key,
                "value": self.value}


class _SetAnimationAt:
    """meshcat's SetAnimation, kept at a path of ours: meshcat's server replays its tree in
    insertion order, and an animation stored at the root would reach a late browser before
    the objects whose materials it animates."""

    def __init__(self, animation: Animation, path: str, repetitions: int) -> None:
        self.animation, self.path, self.repetitions = animation, path, repetitions

    def lower(self) -> dict[str, Any]:
        return {"type": "set_animation", "animations": self.animation.lower(), "path": self.path,
                "options": {"play": True, "repetitions": self.repetitions}}


# --------------------------------------------------------------------------- the scene
class KneeScene:
    """The knee, its muscles and its loads in a meshcat scene.

    Args:
        knee: the knee model (bones from ``knee.visual_model``).
        muscles: its muscle set.
        max_force_n: muscle force drawn red and thickest [N]; None: chosen per sample or
            trial (the largest force rounded up to 1, 2, 2.5 or 5 x 10^k, at least 100 N).
        force_scale_n_per_m: length scale of the reaction force arrow [N/m].
        moment_scale_nm_per_m: length scale of the moment arrow [N m/m].
        spacing_m: distance between the two knees of :meth:`compare` [m]; the second is
            drawn to the right of the first on screen (perpendicular to the view, which looks
            at the lateral side, so mostly anterior): both are then seen at the same size.

    Raises:
        InputError: a scale or the spacing is not a positive number.
    """

    def __init__(self, knee: KneeModel, muscles: MuscleSet, *, max_force_n: float | None = None,
                 force_scale_n_per_m: float = DEFAULT_FORCE_SCALE_N_PER_M,
                 moment_scale_nm_per_m: float = DEFAULT_MOMENT_SCALE_NM_PER_M,
                 spacing_m: float = 0.9) -> None:
        for name, value in [("force_scale_n_per_m", force_scale_n_per_m),
                            ("moment_scale_nm_per_m", moment_scale_nm_per_m),
                            ("spacing_m", spacing_m),
                            ("max_force_n", 1.0 if max_force_n is None else max_force_n)]:
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive number, got {value}")
        self.spacing_m = float(spacing_m)
        self.knee, self.muscles = knee, muscles
        self.max_force_n = max_force_n
        self.force_scale_n_per_m = float(force_scale_n_per_m)
        self.moment_scale_nm_per_m = float(moment_scale_nm_per_m)
        self._data = knee.model.createData()
        self._knee_centre = knee.tibia_placement(np.zeros(3)).translation.copy()
        self._recorder = _Recorder()
        self._server_proc: Any = None
        self.viewer = meshcat.Visualizer(window=self._recorder)
        self._bones: list[MeshcatVisualizer] = []
        self._animation_path = "/meshcat/animation"
        self.viewer["/Background"].set_property("top_color", [1.0, 1.0, 1.0])
        self.viewer["/Background"].set_property("bottom_color", [1.0, 1.0, 1.0])
        for hidden in ("/Grid", "/Axes"):
            self.viewer[hidden].set_property("visible", False)
        self.show_sample(np.zeros(3), np.zeros(len(MUSCLE_NAMES)), np.zeros(3), np.zeros(3))

    # ------------------------------------------------------------------ public API
    @property
    def web_url(self) -> str | None:
        """URL of the live viewer page, once :meth:`start_server` or :meth:`connect` ran."""
        live = self._recorder.live
        return None if live is None else live.web_url

    def show_sample(self, q: np.ndarray, muscle_forces_n: np.ndarray,
                    reaction_force_in_tibia_n: np.ndarray, knee_moment_in_tibia_nm: np.ndarray,
                    label: str = "") -> None:
        """Draw one sample (stops any animation).

        Args:
            q: knee configuration [rad], shape (3,).
            muscle_forces_n: force of each muscle line [N], (10,), MUSCLE_NAMES order.
            reaction_force_in_tibia_n: joint reaction force on the tibia, tibia frame [N], (3,).
            knee_moment_in_tibia_nm: intersegmental moment, tibia frame [N m], (3,).
            label: text shown above the knee.

        Raises:
            InputError: an array of the wrong shape or not finite.
            JointLimitError: q outside the joint limits.
        """
        forces = _checked(muscle_forces_n, "muscle_forces_n", (len(MUSCLE_NAMES),), _MUSCLES)
        reaction = _checked(reaction_force_in_tibia_n, "reaction_force_in_tibia_n", (3,))
        moment = _checked(knee_moment_in_tibia_nm, "knee_moment_in_tibia_nm", (3,))
        q = self.knee.check_q(q)
        max_force = self._max_force(forces)
        self._layout([label], max_force, [f"flexion {np.rad2deg(q[0]):.1f}\N{DEGREE SIGN}"])
        self._stop_animation()
        self._apply(self._poses("knee0", q, forces, reaction, moment, max_force))

    def animate_trial(self, time_s: np.ndarray, q: np.ndarray, muscle_forces_n: np.ndarray,
                      reaction_force_in_tibia_n: np.ndarray, knee_moment_in_tibia_nm: np.ndarray,
                      label: str, repetitions: int = 1) -> None:
        """Animate a trial (meshcat playback: play/pause/time slider under Open Controls).

        Args:
            time_s: sample times [s], shape (n,), increasing.
            q: configurations [rad], (n, 3).
            muscle_forces_n: muscle forces [N], (n, 10), MUSCLE_NAMES order.
            reaction_force_in_tibia_n: joint reaction force on the tibia, tibia frame [N], (n, 3).
            knee_moment_in_tibia_nm: intersegmental moment, tibia frame [N m], (n, 3).
            label: text shown above the knee (e.g. the criterion).
            repetitions: times the animation plays when loaded.

        Raises:
            InputError: arrays of the wrong or mismatched shapes, not finite, time not increasing.
            JointLimitError: a configuration outside the joint limits.
        """
        loads = TrialLoads(label, muscle_forces_n, reaction_force_in_tibia_n,
                           knee_moment_in_tibia_nm)
        self._animate(time_s, q, [loads], repetitions)

    def compare(self, time_s: np.ndarray, q: np.ndarray, first: TrialLoads, second: TrialLoads,
                repetitions: int = 1) -> None:
        """Animate two criteria side by side on the same kinematics, with one colour scale.

        The second knee is drawn ``spacing_m`` right of the first; each knee is labelled.

        Raises:
            InputError, JointLimitError: as :meth:`animate_trial`, naming the criterion.
        """
        self._animate(time_s, q, [first, second], repetitions)

    def describe(self) -> dict[str, dict[str, Any]]:
        """The scene tree as sent: for each path with an object, a transform or properties, the
        object's and geometry's types (None if no object) and its properties."""
        out = {}
        for path, node in self._recorder.root.walk():
            if node.object is None and not node.properties and node.transform is None:
                continue
            entry: dict[str, Any] = {"object": None, "geometry": None, "properties": {
                key: command["value"] for key, command in node.properties.items()}}
            if node.object is not None:
                lowered = node.object["object"]
                entry["object"] = lowered["object"]["type"]
                entry["geometry"] = lowered["geometries"][0]["type"]
            out["/" + "/".join(path)] = entry
        return out

    def static_html(self, title: str = "kneepin") -> str:
        """The scene as one self-contained HTML page (meshcat's viewer inlined, no server)."""
        script = (importlib.resources.files("meshcat") / "viewer" / "dist" / "main.min.js")
        calls = "\n".join(f'run("{base64.b64encode(_pack(c)).decode()}");'
                          for c in self._recorder.commands())
        return _HTML.format(title=html.escape(title), viewer=script.read_text(), commands=calls)

    def export_html(self, path: str | Path, title: str = "kneepin") -> Path:
        """Write :meth:`static_html` to a file (it opens from disk, with no server).

        Returns:
            The path written.

        Raises:
            InputError: the folder does not exist.
        """
        path = Path(path)
        if not path.parent.is_dir():
            raise InputError(f"cannot write {path}: folder {path.parent} does not exist")
        path.write_text(self.static_html(title), encoding="utf-8")
        return path

    def start_server(self) -> str:
        """Start a meshcat server (a subprocess) and mirror the scene to it.

        Returns:
            The URL of the viewer page.
        """
        from meshcat.servers.zmqserver import start_zmq_server_as_subprocess

        self.close()
        self._server_proc, zmq_url, web_url = start_zmq_server_as_subprocess()
        self._attach(_LiveLink(zmq_url, web_url))
        return web_url

    def connect(self, zmq_url: str) -> str:
        """Mirror the scene to a running meshcat server (``meshcat-server``).

        Args:
            zmq_url: its zmq address, e.g. ``tcp://127.0.0.1:6000``.

        Returns:
            The URL of the viewer page.

        Raises:
            KneepinError: no server answered within SERVER_TIMEOUT_S.
        """
        self.close()
        self._attach(_LiveLink(zmq_url))
        return self._recorder.live.web_url

    def close(self) -> None:
        """Detach from the live server, and stop it if :meth:`start_server` started it."""
        if self._recorder.live is not None:
            self._recorder.live.close()
            self._recorder.live = None
        if self._server_proc is not None:
            self._server_proc.kill()
            self._server_proc.wait()
            self._server_proc = None

    # ------------------------------------------------------------------ internals
    def _attach(self, link: _LiveLink) -> None:
        link.send({"type": "delete", "path": "/meshcat"})
        for command in self._recorder.commands():
            link.send(command)
        self._recorder.live = link

    def _max_force(self, forces: np.ndarray) -> float:
        if self.max_force_n is not None:
            return float(self.max_force_n)
        return _nice_ceiling(float(np.max(forces, initial=0.0)))

    def _stop_animation(self) -> None:
        self.viewer[self._animation_path].delete()
        self.viewer.window.send(_SetAnimationAt(Animation(), self._animation_path, 1))

    def _animate(self, time_s: np.ndarray, q: np.ndarray, trials: list[TrialLoads],
                 repetitions: int) -> None:
        if isinstance(repetitions, bool) or not isinstance(repetitions, int) or repetitions < 1:
            raise InputError(f"repetitions must be a positive integer, got {repetitions!r}")
        time_s = _checked(time_s, "time_s", (-1,))
        n = len(time_s)
        if n == 0:
            raise InputError("time_s must hold at least one sample")
        if np.any(np.diff(time_s) <= 0):
            i = int(np.argmax(np.diff(time_s) <= 0)) + 1
            raise InputError(f"time_s must increase strictly; time_s[{i}] = {time_s[i]:g} s "
                             f"follows time_s[{i - 1}] = {time_s[i - 1]:g} s")
        q = _checked(q, "q", (n, 3))
        for i in range(n):
            self.knee.check_q(q[i], name=f"q[{i}]")
        loads = []
        for trial in trials:
            prefix = f"{trial.label!r}: " if len(trials) > 1 else ""
            loads.append((
                _checked(trial.muscle_forces_n, "muscle_forces_n", (n, len(MUSCLE_NAMES)),
                         _MUSCLES, prefix),
                _checked(trial.reaction_force_in_tibia_n, "reaction_force_in_tibia_n", (n, 3),
                         "", prefix),
                _checked(trial.knee_moment_in_tibia_nm, "knee_moment_in_tibia_nm", (n, 3),
                         "", prefix)))
        max_force = self._max_force(np.array([f for f, _, _ in loads]))
        step = int(np.ceil(n / MAX_FRAME_LABELS))
        shown = list(range(0, n, step))
        texts = [f"t {time_s[i]:.2f} s   flexion {np.rad2deg(q[i, 0]):.1f}\N{DEGREE SIGN}"
                 for i in shown]
        self._layout([t.label for t in trials], max_force, texts)
        self._stop_animation()
        times = (time_s - time_s[0]).tolist()
        tracks: dict[str, dict[str, tuple[str, list]]] = {}
        for i in range(n):
            poses: dict[str, _Pose] = {}
            for k, (forces, reaction, moment) in enumerate(loads):
                poses |= self._poses(f"knee{k}", q[i], forces[i], reaction[i], moment[i],
                                     max_force)
            if i == 0:  # the still scene (before playback; and where a track is constant)
                self._apply(poses)
            for path, pose in poses.items():
                node = tracks.setdefault(path, {})
                quaternion = pin.Quaternion(pose.rotation).coeffs().tolist()  # x, y, z, w
                for prop, jstype, value in [
                        ("position", "vector3", pose.position.tolist()),
                        ("quaternion", "quaternion", quaternion),
                        ("scale", "vector3", np.asarray(pose.scale, float).tolist()),
                        ("visible", "boolean", bool(pose.visible))]:
                    node.setdefault(prop, (jstype, []))[1].append(value)
                if pose.rgb is not None:
                    tracks.setdefault(path + "/<object>", {}).setdefault(
                        "material.color", ("color", []))[1].append(pose.rgb.tolist())
        for j in range(len(shown)):  # time/flexion texts: one visible at a time
            visible = [shown[j] <= i < (shown[j + 1] if j + 1 < len(shown) else n)
                       for i in range(n)]
            tracks[f"overlay/hud/f{j}"] = {"visible": ("boolean", visible)}
        animation = Animation()
        for path, props in tracks.items():
            clip = AnimationClip(fps=1)  # key times in seconds
            for prop, (jstype, values) in props.items():
                if any(v != values[0] for v in values):
                    clip.tracks[prop] = AnimationTrack(prop, jstype, list(times), values)
            if clip.tracks:
                animation.clips[MeshcatPath(("meshcat", *path.split("/")))] = clip
        self.viewer.window.send(_SetAnimationAt(animation, self._animation_path, repetitions))

    def _apply(self, poses: dict[str, _Pose]) -> None:
        for path, pose in poses.items():
            node = self.viewer[path]
            node.set_transform(pose.matrix())
            node.set_property("visible", pose.visible)
            if pose.rgb is not None:
                node.set_property("color", [*map(float, pose.rgb), 1.0])

    def _layout(self, labels: list[str], max_force_n: float, hud_texts: list[str]) -> None:
        """(Re)build the knees, the camera and the overlay for len(labels) knees."""
        n_knees = len(labels)
        while len(self._bones) < n_knees:
            self._add_knee(f"knee{len(self._bones)}")
        while len(self._bones) > n_knees:
            self._bones.pop()
            self.viewer[f"knee{len(self._bones)}"].delete()
        toward_camera = _VIEW_DIRECTION / np.linalg.norm(_VIEW_DIRECTION)
        right = np.cross(-toward_camera, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, -toward_camera)
        offsets = [self.spacing_m * (k - (n_knees - 1) / 2) * right for k in range(n_knees)]
        for k, offset in enumerate(offsets):
            placement = np.eye(4)
            placement[:3, :3] = PELVIS_TO_DISPLAY
            placement[:3, 3] = offset - PELVIS_TO_DISPLAY @ self._knee_centre
            self.viewer[f"knee{k}"].set_transform(placement)
        # camera: the knees' span plus 0.65 m each side fills the width of a 4:3 window
        half_width = 0.65 + float(np.linalg.norm(offsets[-1] - offsets[0])) / 2
        half_height = half_width * _SCREEN_PX[1] / _SCREEN_PX[0]
        distance = half_height / np.tan(_FOV_RAD / 2)
        camera = distance * toward_camera
        self.viewer["/Cameras/default/rotated/<object>"].set_property(
            "position", [float(camera[0]), float(camera[2]), float(-camera[1])])
        # overlay: a plane through the origin facing the camera, 1 unit = 1 screen pixel
        metres_per_px = 2 * half_height / _SCREEN_PX[1]
        overlay = np.eye(4)
        overlay[:3, :3] = metres_per_px * np.column_stack([right, up, toward_camera])
        overlay[:3, 3] = metres_per_px * (-_SCREEN_PX[0] / 2 * right + _SCREEN_PX[1] / 2 * up)
        self.viewer["overlay"].delete()
        self.viewer["overlay"].set_transform(overlay)
        self._draw_legend(max_force_n)
        for k, (label, offset) in enumerate(zip(labels, offsets)):
            if label:
                x_px = _SCREEN_PX[0] / 2 + float(offset @ right) / metres_per_px
                y_px = 60 if n_knees == 1 else 175  # below the legend
                self._put(f"overlay/labels/k{k}", _text(label, 26), x_px, y_px)
        for j, text in enumerate(hud_texts):
            self._put(f"overlay/hud/f{j}", _text(text, 22), 150, _SCREEN_PX[1] - 40,
                      visible=j == 0)

    def _add_knee(self, root: str) -> None:
        bones = MeshcatVisualizer(self.knee.model, None, self.knee.visual_model)
        bones.initViewer(viewer=self.viewer)
        bones.loadViewerModel(rootNodeName=root)
        self._bones.append(bones)
        for name in MUSCLE_NAMES:
            n_segments = max(len(self.muscles.paths[name]) - 1, 1) if name != "QUAD" else 1
            for j in range(n_segments):
                self.viewer[f"{root}/muscles/{name}/s{j}"].set_object(
                    _cylinder(1.0, 1.0), mg.MeshPhongMaterial(color=_hex(COLD_RGB)))
        for name, rgb, n_heads in [("reaction", REACTION_RGB, 1), ("moment", MOMENT_RGB, 2)]:
            arrow = self.viewer[f"{root}/arrows/{name}"]
            arrow["shaft"].set_object(_cylinder(1.0, 1.0), mg.MeshPhongMaterial(color=_hex(rgb)))
            for h in range(n_heads):
                arrow[f"head{h}"].set_object(
                    _cylinder(_ARROW_HEAD_RADIUS_M, _ARROW_HEAD_LENGTH_M, radius_top=0.0),
                    mg.MeshPhongMaterial(color=_hex(rgb)))

    def _draw_legend(self, max_force_n: float) -> None:
        legend = "overlay/legend"
        reaction_cm = self.force_scale_n_per_m / 100
        moment_cm = self.moment_scale_nm_per_m / 100
        self.viewer.window.send(_SetRawProperty(f"/meshcat/{legend}", "userData", {
            "muscle_colour": f"linear RGB from {_hex(COLD_RGB):06x} at 0 N to "
                             f"{_hex(HOT_RGB):06x} at {max_force_n:g} N (clipped)",
            "muscle_radius_m": [MIN_RADIUS_M, MAX_RADIUS_M],
            "max_force_n": max_force_n,
            "reaction_force_scale_n_per_m": self.force_scale_n_per_m,
            "knee_moment_scale_nm_per_m": self.moment_scale_nm_per_m}))
        x0, y0 = _SCREEN_PX[0] - 320, 40  # top right, below meshcat's "Open Controls"
        self._put(f"{legend}/title", _text("muscle force", 22), x0 + 100, y0)
        n_boxes = 8
        for j in range(n_boxes):
            rgb = force_rgb(max_force_n * j / (n_boxes - 1), max_force_n)
            self._put(f"{legend}/bar{j}", mg.Mesh(mg.Box([20.0, 14.0, 1.0]), _flat(rgb)),
                      x0 + 30 + 20 * j, y0 + 28)
        self._put(f"{legend}/min", _text("0 N", 18), x0 + 30, y0 + 50)
        self._put(f"{legend}/max", _text(f"{max_force_n:g} N", 18), x0 + 170, y0 + 50)
        for j, (name, rgb, text) in enumerate([
                ("reaction", REACTION_RGB, f"reaction force: 1 cm = {reaction_cm:g} N"),
                ("moment", MOMENT_RGB, f"knee moment: 1 cm = {moment_cm:g} N\N{MIDDLE DOT}m")]):
            y_px = y0 + 80 + 26 * j
            self._put(f"{legend}/{name}_key", mg.Mesh(mg.Box([24.0, 6.0, 1.0]), _flat(rgb)),
                      x0 + 32, y_px)
            self._put(f"{legend}/{name}", _text(text, 18), x0 + 175, y_px)

    def _put(self, path: str, obj: mg.Mesh, x_px: float, y_px: float,
             visible: bool = True) -> None:
        """An overlay object centred at a pixel of the screen (from its top-left corner)."""
        node = self.viewer[path]
        node.set_object(obj)
        node.set_transform(_Pose(np.array([x_px, -y_px, 0.0]), np.eye(3), np.ones(3)).matrix())
        if not visible:
            node.set_property("visible", False)

    def _poses(self, root: str, q: np.ndarray, forces: np.ndarray, reaction: np.ndarray,
               moment: np.ndarray, max_force_n: float) -> dict[str, _Pose]:
        """Placement (pelvis frame) of every moving node of a knee at one sample."""
        knee, data = self.knee, self._data
        bones = self._bones[int(root.removeprefix("knee"))]
        poses: dict[str, _Pose] = {}
        paths = muscle_path_points(self.muscles, q, data)  # runs the forward kinematics
        pin.updateGeometryPlacements(knee.model, data, knee.visual_model, bones.visual_data)
        for g, geometry in enumerate(knee.visual_model.geometryObjects):
            placement = bones.visual_data.oMg[g]
            name = bones.getViewerNodeName(geometry, pin.GeometryType.VISUAL)
            poses[name] = _Pose(placement.translation.copy(), placement.rotation.copy(),
                                np.asarray(geometry.meshScale, float))
        colours = force_rgb(forces, max_force_n)
        radii = force_radius_m(forces, max_force_n)
        for i, name in enumerate(MUSCLE_NAMES):
            points = paths[name]
            n_segments = 1 if name == "QUAD" else max(len(self.muscles.paths[name]) - 1, 1)
            for j in range(n_segments):
                path = f"{root}/muscles/{name}/s{j}"
                if j + 1 < len(points):
                    a, b = points[j], points[j + 1]
                    length = float(np.linalg.norm(b - a))
                    poses[path] = _Pose((a + b) / 2, _y_to((b - a) / max(length, 1e-12)),
                                        np.array([radii[i], length, radii[i]]), True, colours[i])
                else:  # a via point is inactive at this flexion
                    poses[path] = _Pose(points[-1], np.eye(3), np.full(3, 1e-6), False,
                                        colours[i])
        tibia = data.oMf[knee.tibia_frame_id]
        for name, vector, metres_per_unit, n_heads in [
                ("reaction", reaction, 1 / self.force_scale_n_per_m, 1),
                ("moment", moment, 1 / self.moment_scale_nm_per_m, 2)]:
            poses |= _arrow(f"{root}/arrows/{name}", tibia.translation,
                            tibia.rotation @ vector * metres_per_unit, n_heads)
        return poses


def _arrow(path: str, origin: np.ndarray, vector: np.ndarray, n_heads: int) -> dict[str, _Pose]:
    """Placements of an arrow's group, shaft and heads for a vector (pelvis frame) [m]."""
    length = float(np.linalg.norm(vector))
    heads = n_heads * _ARROW_HEAD_LENGTH_M
    shrink = min(1.0, length / heads)  # short arrows: smaller heads, no shaft
    shaft = max(length - heads, 1e-6)
    direction = vector / length if length > 1e-9 else np.array([0.0, 1.0, 0.0])
    poses = {
        path: _Pose(origin.copy(), _y_to(direction), np.ones(3), length > 1e-9),
        f"{path}/shaft": _Pose(np.array([0.0, shaft / 2, 0.0]), np.eye(3),
                               np.array([_ARROW_SHAFT_RADIUS_M, shaft, _ARROW_SHAFT_RADIUS_M])),
    }
    for h in range(n_heads):
        tip = length - h * _ARROW_HEAD_LENGTH_M * shrink
        poses[f"{path}/head{h}"] = _Pose(np.array([0.0, tip - _ARROW_HEAD_LENGTH_M * shrink / 2,
                                                   0.0]), np.eye(3), np.full(3, shrink))
    return poses


_MUSCLES = f"muscles in the order {', '.join(MUSCLE_NAMES)}"


def _checked(x: Any, name: str, shape: tuple[int, ...], meaning: str = "",
             prefix: str = "") -> np.ndarray:
    """A finite float array of the given shape (-1: any length), or an InputError naming it."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"{prefix}{name} must be an array of numbers: {err}") from err
    if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape)):
        expected = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + \
                   ("," if len(shape) == 1 else "") + ")"
        why = f" ({meaning})" if meaning else ""
        raise InputError(f"{prefix}{name} must have shape {expected}{why}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{prefix}{name} must be finite; non-finite entry at index "
                         f"{tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])}")
    return arr


def _nice_ceiling(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k that is >= x, at least 100."""
    x = max(x, 100.0)
    decade = 10.0 ** np.floor(np.log10(x))
    return next(m * decade for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * decade >= x * (1 - 1e-12))


_HTML = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{margin: 0;}} #meshcat-pane {{width: 100vw; height: 100vh; overflow: hidden;}}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>
{viewer}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
function run(b64) {{
    const text = atob(b64), bytes = new Uint8Array(text.length);
    for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
    viewer.handle_command_bytearray(bytes);
}}
{commands}
</script>
</body>
</html>
"""


def view(knee: KneeModel | None = None, muscles: MuscleSet | None = None,
         q: np.ndarray | None = None, zmq_url: str | None = None) -> KneeScene:
    """Show the knee in a live meshcat viewer (for ``kneepin view``).

    Args:
        knee: the knee model (default: the shipped model, seated).
        muscles: its muscles (default: the shipped table).
        q: configuration to show [rad], (3,) (default: 0); muscles drawn at 0 N.
        zmq_url: a running meshcat server's zmq address; None starts a server.

    Returns:
        The scene; ``scene.web_url`` is the page to open. Call ``scene.close()`` when done.
    """
    from kneepin.model import load_knee_model

    knee = load_knee_model() if knee is None else knee
    muscles = MuscleSet(knee) if muscles is None else muscles
    scene = KneeScene(knee, muscles)
    if q is not None:
        scene.show_sample(q, np.zeros(len(MUSCLE_NAMES)), np.zeros(3), np.zeros(3))
    if zmq_url is None:
        scene.start_server()
    else:
        scene.connect(zmq_url)
    return scene
