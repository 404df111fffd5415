"""A robot model for kinematics and body projection: a URDF through pinocchio.

Detectors that compare observed with expected motion need the camera pose
(which moves when the torso or head moves) and the robot's own body in the
image. Both come from forward kinematics of the recorded joint positions,
so this module wraps pinocchio with what taskmon needs and nothing more:

- :meth:`RobotModel.load` accepts ``bundled:<name>`` (URDFs shipped in
  ``taskmon/robot/urdf``), a path (relative to the task file), or
  ``example-robot-data:<name>`` when that optional package is installed;
- :meth:`RobotModel.frame_pose` / :meth:`RobotModel.camera_pose` give 4x4
  poses in the model's root frame (the robot base);
- :attr:`RobotModel.geometries` lists each link geometry as a vertex set in
  its link frame, enough for a convex hull per geometry
  (:mod:`taskmon.robot.projection`) and for the simulator's renderer.

Joint values can be given as a full pinocchio configuration, or by name
(:meth:`RobotModel.configuration`), because recorded trials list joints in
their own order and often include joints the model lacks (and vice versa).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from taskmon.errors import TaskmonError

BUNDLED_DIR = Path(__file__).resolve().parent / "urdf"
CYLINDER_SEGMENTS = 12


@dataclass
class LinkGeometry:
    """One geometry (box, cylinder, sphere or mesh) attached to a link.

    ``vertices`` (N, 3) are in the link frame (the geometry's origin already
    applied); ``faces`` index into them, each a convex planar polygon with
    outward normal by the right-hand rule (counter-clockwise seen from
    outside). Meshes carry no faces: only their convex hull is used.
    """

    link: str
    kind: str  # box | cylinder | sphere | mesh
    vertices: np.ndarray
    faces: list[np.ndarray] = field(default_factory=list)
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    frame_id: int = -1  # pinocchio frame of the link


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def box_mesh(size: Sequence[float]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Vertices and outward faces of a box centred at the origin."""
    sx, sy, sz = (float(s) / 2 for s in size)
    v = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)])
    # index = 4*ix + 2*iy + iz
    faces = [np.array(f) for f in ([0, 1, 3, 2], [4, 6, 7, 5],  # -x, +x
                                   [0, 4, 5, 1], [2, 3, 7, 6],  # -y, +y
                                   [0, 2, 6, 4], [1, 5, 7, 3])]  # -z, +z
    return v, faces


def cylinder_mesh(radius: float, length: float, segments: int = CYLINDER_SEGMENTS
                  ) -> tuple[np.ndarray, list[np.ndarray]]:
    """A prism approximating a cylinder along z, centred at the origin."""
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    h = length / 2
    v = np.concatenate([np.c_[ring, np.full(segments, -h)], np.c_[ring, np.full(segments, h)]])
    faces = [np.array([i, (i + 1) % segments, segments + (i + 1) % segments, segments + i]) for i in range(segments)]
    faces.append(np.arange(segments)[::-1].copy())  # bottom, seen from below
    faces.append(np.arange(segments, 2 * segments))  # top
    return v, faces


def sphere_mesh(radius: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """An octahedron-refined point set; only its hull is used."""
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    pts = [[0, 0, radius], [0, 0, -radius]]
    for el in (-0.8, -0.35, 0.0, 0.35, 0.8):
        pts += [[radius * math.cos(el) * math.cos(t), radius * math.cos(el) * math.sin(t), radius * math.sin(el)]
                for t in a]
    return np.array(pts, dtype=np.float64), []


def read_stl_vertices(path: Path) -> np.ndarray:
    """Vertices of an STL file (binary or ASCII), for a convex hull."""
    data = path.read_bytes()
    if data[:5].lower() == b"solid" and b"facet" in data[:400]:
        rows = [line.split()[1:4] for line in data.decode("ascii", "replace").splitlines()
                if line.strip().startswith("vertex")]
        return np.array(rows, dtype=np.float64)
    n = int(np.frombuffer(data[80:84], dtype="<u4")[0])
    records = np.frombuffer(data[84:84 + 50 * n], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)),
                                                                     ("a", "<u2")]))
    return records["v"].reshape(-1, 3).astype(np.float64)


def _hull_subset(points: np.ndarray, limit: int = 64) -> np.ndarray:
    """Keep a mesh's point set small: its extreme points along many directions."""
    if len(points) <= limit:
        return points
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(limit, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    idx = np.unique(np.argmax(points @ dirs.T, axis=0))
    return points[idx]


def parse_urdf_geometry(urdf: Path, source: str = "visual") -> list[LinkGeometry]:
    """Link geometries of a URDF (``source`` visual or collision; a link lacking it falls back to the other)."""
    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as exc:
        raise TaskmonError(f"{urdf}: not a readable URDF ({exc})") from None
    materials: dict[str, tuple[float, float, float]] = {}
    for mat in root.findall("material"):
        color = mat.find("color")
        if color is not None and mat.get("name"):
            materials[mat.get("name", "")] = tuple(float(c) for c in color.get("rgba", "0.7 0.7 0.7 1").split()[:3])
    other = "collision" if source == "visual" else "visual"
    out: list[LinkGeometry] = []
    for link in root.findall("link"):
        elements = link.findall(source) or link.findall(other)
        for element in elements:
            geom = element.find("geometry")
            if geom is None or len(geom) == 0:
                continue
            shape = geom[0]
            origin = element.find("origin")
            xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
            rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            faces: list[np.ndarray] = []
            if shape.tag == "box":
                verts, faces = box_mesh([float(v) for v in shape.get("size", "0 0 0").split()])
            elif shape.tag == "cylinder":
                verts, faces = cylinder_mesh(float(shape.get("radius", 0)), float(shape.get("length", 0)))
            elif shape.tag == "sphere":
                verts, faces = sphere_mesh(float(shape.get("radius", 0)))
            elif shape.tag == "mesh":
                filename = shape.get("filename", "")
                path = Path(filename.replace("file://", ""))
                if not path.is_absolute():
                    path = urdf.parent / path
                if path.suffix.lower() != ".stl" or not path.exists():
                    continue  # non-STL meshes (DAE, OBJ) are skipped: the hull needs only a point set
                scale = np.array([float(v) for v in shape.get("scale", "1 1 1").split()])
                verts = _hull_subset(read_stl_vertices(path) * scale)
            else:
                continue
            verts = verts @ _rpy_matrix(*rpy).T + xyz
            color = (0.7, 0.7, 0.7)
            mat = element.find("material")
            if mat is not None:
                c = mat.find("color")
                if c is not None:
                    color = tuple(float(v) for v in c.get("rgba", "0.7 0.7 0.7 1").split()[:3])
                elif mat.get("name") in materials:
                    color = materials[mat.get("name", "")]
            out.append(LinkGeometry(link=link.get("name", ""), kind=shape.tag, vertices=verts, faces=faces,
                                    color=color))  # type: ignore[arg-type]
    return out


class RobotModel:
    """A URDF's kinematics (pinocchio) and link geometry (vertex sets per geometry)."""

    def __init__(self, urdf_path: Path, geometry_source: str = "visual") -> None:
        import pinocchio as pin

        self.urdf_path = Path(urdf_path)
        try:
            self.model = pin.buildModelFromUrdf(str(self.urdf_path))
        except (RuntimeError, ValueError) as exc:
            raise TaskmonError(f"{self.urdf_path}: pinocchio cannot build a model from this URDF ({exc})") from None
        self.data = self.model.createData()
        self.name = self.model.name
        self.geometries = parse_urdf_geometry(self.urdf_path, geometry_source)
        for g in self.geometries:
            g.frame_id = self._frame_id(g.link)
        # joints with one position coordinate, in pinocchio order (universe excluded)
        self.joint_names: tuple[str, ...] = tuple(
            self.model.names[j] for j in range(1, self.model.njoints) if self.model.joints[j].nq >= 1)
        self._idx_q = {self.model.names[j]: (self.model.joints[j].idx_q, self.model.joints[j].nq)
                       for j in range(1, self.model.njoints)}

    # -- construction ---------------------------------------------------------------
    @classmethod
    def load(cls, urdf_spec: str, task_file_dir: str | Path | None = None,
             geometry_source: str = "visual") -> RobotModel:
        """Load ``bundled:<name>``, ``example-robot-data:<name>`` or a URDF path (relative to the task file)."""
        if urdf_spec.startswith("bundled:"):
            name = urdf_spec.split(":", 1)[1]
            path = BUNDLED_DIR / f"{name}.urdf"
            if not path.exists():
                known = ", ".join(sorted(p.stem for p in BUNDLED_DIR.glob("*.urdf")))
                raise TaskmonError(f"robot.urdf: no bundled URDF {name!r} (bundled: {known})")
            return cls(path, geometry_source)
        if urdf_spec.startswith("example-robot-data:"):
            return cls(_example_robot_data_urdf(urdf_spec.split(":", 1)[1]), geometry_source)
        path = Path(urdf_spec)
        if not path.is_absolute() and task_file_dir is not None:
            path = Path(task_file_dir) / path
        if not path.exists():
            raise TaskmonError(f"robot.urdf: URDF file {str(path)!r} does not exist")
        return cls(path, geometry_source)

    def _frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            names = sorted({f.name for f in self.model.frames})
            raise TaskmonError(f"{self.urdf_path.name}: no frame {name!r} in the robot model "
                               f"(frames: {', '.join(names[:40])}{' ...' if len(names) > 40 else ''})")
        return int(self.model.getFrameId(name))

    def has_frame(self, name: str) -> bool:
        return bool(self.model.existFrame(name))

    def frame_id(self, name: str) -> int:
        """Pinocchio id of a frame (link or joint name); TaskmonError listing the frames if absent."""
        return self._frame_id(name)

    def forward(self, q: np.ndarray) -> None:
        """Run forward kinematics once; then read several frames with :meth:`placement`."""
        self._forward(q)

    def placement(self, frame_id: int) -> np.ndarray:
        """4x4 pose of a frame after the last :meth:`forward` call."""
        return np.array(self.data.oMf[frame_id].homogeneous)

    # -- configurations ---------------------------------------------------------------
    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def neutral(self) -> np.ndarray:
        import pinocchio as pin

        return np.asarray(pin.neutral(self.model), dtype=np.float64)

    def configuration(self, values: Mapping[str, float] | np.ndarray,
                      names: Sequence[str] | None = None) -> np.ndarray:
        """A pinocchio configuration from joint values by name.

        ``values`` is a mapping name -> position, or an array aligned with
        ``names``. Joints the model lacks are ignored; joints not given stay
        at the neutral position. Continuous joints (cos, sin) get the angle.
        """
        if not isinstance(values, Mapping):
            if names is None:
                raise TaskmonError("configuration(): joint values given as an array need their joint names")
            values = dict(zip(names, np.asarray(values, dtype=np.float64).reshape(-1)))
        q = self.neutral()
        for name, value in values.items():
            slot = self._idx_q.get(str(name))
            if slot is None:
                continue
            i, nq = slot
            if nq == 1:
                q[i] = value
            elif nq == 2:
                q[i], q[i + 1] = math.cos(value), math.sin(value)
        return q

    def configurations(self, values: np.ndarray, names: Sequence[str]) -> np.ndarray:
        """(T, nq) configurations from (T, K) joint values named ``names`` (vectorised over 1-dof joints)."""
        values = np.asarray(values, dtype=np.float64)
        out = np.tile(self.neutral(), (len(values), 1))
        for k, name in enumerate(names):
            slot = self._idx_q.get(str(name))
            if slot is None:
                continue
            i, nq = slot
            if nq == 1:
                out[:, i] = values[:, k]
            elif nq == 2:
                out[:, i], out[:, i + 1] = np.cos(values[:, k]), np.sin(values[:, k])
        return out

    # -- kinematics ---------------------------------------------------------------------
    def _forward(self, q: np.ndarray) -> None:
        import pinocchio as pin

        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if len(q) != self.model.nq:
            raise TaskmonError(f"{self.name}: configuration has {len(q)} values, the model needs {self.model.nq} "
                               f"(use RobotModel.configuration to map named joints)")
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)

    def frame_pose(self, q: np.ndarray, frame: str) -> np.ndarray:
        """4x4 pose of ``frame`` in the root (base) frame at configuration ``q``."""
        fid = self._frame_id(frame)
        self._forward(q)
        return np.array(self.data.oMf[fid].homogeneous)

    def frame_poses(self, q: np.ndarray, frames: Sequence[str]) -> dict[str, np.ndarray]:
        """Several frames' poses from one forward-kinematics pass."""
        ids = [self._frame_id(f) for f in frames]
        self._forward(q)
        return {f: np.array(self.data.oMf[i].homogeneous) for f, i in zip(frames, ids)}

    def camera_pose(self, q: np.ndarray, camera_frame: str, base_frame: str | None = None) -> np.ndarray:
        """4x4 pose of the camera's optical frame in the base frame (root frame if ``base_frame`` is None)."""
        if base_frame is None:
            return self.frame_pose(q, camera_frame)
        poses = self.frame_poses(q, [camera_frame, base_frame])
        return np.linalg.inv(poses[base_frame]) @ poses[camera_frame]

    def camera_trajectory(self, qs: np.ndarray, camera_frame: str) -> np.ndarray:
        """(T, 4, 4) camera poses for (T, nq) configurations."""
        fid = self._frame_id(camera_frame)
        out = np.empty((len(qs), 4, 4))
        for t, q in enumerate(qs):
            self._forward(q)
            out[t] = self.data.oMf[fid].homogeneous
        return out

    def link_poses(self, q: np.ndarray) -> np.ndarray:
        """(G, 4, 4) pose of each geometry's link frame, in :attr:`geometries` order."""
        self._forward(q)
        return np.stack([self.data.oMf[g.frame_id].homogeneous for g in self.geometries]) if self.geometries \
            else np.zeros((0, 4, 4))

    def geometry_vertices(self, q: np.ndarray) -> list[np.ndarray]:
        """Each geometry's vertices in the base frame at ``q``."""
        poses = self.link_poses(q)
        return [g.vertices @ T[:3, :3].T + T[:3, 3] for g, T in zip(self.geometries, poses)]


def _example_robot_data_urdf(name: str) -> Path:
    try:
        import example_robot_data  # type: ignore[import-not-found]
    except ImportError:
        raise TaskmonError(f"robot.urdf: 'example-robot-data:{name}' needs the optional package example-robot-data "
                           f"(pip install example-robot-data), which is not installed") from None
    try:
        robot = example_robot_data.load(name)
    except Exception as exc:  # the package raises a variety of errors for unknown names
        raise TaskmonError(f"robot.urdf: example-robot-data has no robot {name!r} ({exc})") from None
    path = getattr(robot, "urdf", None) or getattr(getattr(robot, "model", None), "name", None)
    loader = getattr(example_robot_data, "robots_loader", None)
    if loader is not None and hasattr(loader, "ROBOTS") and name in loader.ROBOTS:
        inst = loader.ROBOTS[name]()
        candidate = getattr(inst, "df_path", None) or getattr(inst, "urdf_path", None)
        if candidate:
            path = candidate
    if not path or not Path(str(path)).exists():
        raise TaskmonError(f"robot.urdf: cannot find the URDF file of example-robot-data robot {name!r}")
    return Path(str(path))
