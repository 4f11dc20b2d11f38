"""Baxter's visual meshes for the live 3D view: the COLLADA files of example-robot-data, read
with the standard library and numpy (positions and triangles only), thinned by vertex clustering
so that a browser rendering in software still draws them, and placed on the links pybullet keeps.

pybullet merges fixed links (``URDF_MERGE_FIXED_LINKS``), so a mesh of a merged link (the torso
on the base, the head on the torso) is carried by its nearest kept ancestor, at the offset of
the fixed joints between them (:func:`control.backends.sim.baxter_urdf.fixed_chain_offset`).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from control.geometry import quat_to_matrix
from control.types import FloatArray

# The links drawn (the pedestal is the mecanum base's box; the grippers' fingers are left out).
DRAWN = (
    "torso",
    "head",
    "screen",
    "upper_shoulder",
    "lower_shoulder",
    "upper_elbow",
    "lower_elbow",
    "upper_forearm",
    "lower_forearm",
    "wrist",
    "gripper_base_link",
)
CELL_M = 0.012  # the clustering grid: detail finer than this is not drawn
COLOURS = {"torso": (60, 60, 66), "head": (60, 60, 66), "screen": (40, 40, 44), "gripper_base_link": (50, 50, 55)}
ARM_COLOUR = (178, 34, 34)


@dataclass(frozen=True)
class MeshPart:
    """One drawn mesh: its vertices and triangles in the frame of ``link`` (a link pybullet keeps)."""

    name: str
    link: str
    vertices: np.ndarray  # float32 (n, 3), metres
    faces: np.ndarray
    colour: tuple[int, int, int]


def _floats(text: str | None) -> np.ndarray:
    return np.array((text or "").split(), dtype=float)


def read_collada(path: str | Path) -> tuple[FloatArray, np.ndarray]:
    """The triangles of a COLLADA file, in metres: (vertices (n, 3), faces (m, 3)).

    Reads ``<triangles>`` and ``<polylist>`` (polygons are fanned into triangles), applies the
    ``<node>`` matrices of the visual scene and the file's unit."""
    root = ET.parse(path).getroot()
    ns = {"c": root.tag.split("}")[0].strip("{")} if root.tag.startswith("{") else {"c": ""}
    q = (lambda tag: f"c:{tag}") if ns["c"] else (lambda tag: tag)
    unit = root.find(f"{q('asset')}/{q('unit')}", ns)
    scale = float(unit.get("meter", "1")) if unit is not None else 1.0
    geometries: dict[str, tuple[FloatArray, np.ndarray]] = {}
    for geometry in root.iter(f"{{{ns['c']}}}geometry" if ns["c"] else "geometry"):
        mesh = geometry.find(q("mesh"), ns)
        if mesh is None:
            continue
        sources = {
            s.get("id"): _floats(s.findtext(q("float_array"), namespaces=ns)) for s in mesh.findall(q("source"), ns)
        }
        vertices_el = mesh.find(q("vertices"), ns)
        if vertices_el is None:
            continue
        position_input = next((i for i in vertices_el.findall(q("input"), ns) if i.get("semantic") == "POSITION"), None)
        if position_input is None:
            continue
        positions = sources[str(position_input.get("source", "")).lstrip("#")].reshape(-1, 3)
        faces: list[np.ndarray] = []
        for kind in ("triangles", "polylist"):
            for prim in mesh.findall(q(kind), ns):
                inputs = prim.findall(q("input"), ns)
                stride = max(int(i.get("offset", "0")) for i in inputs) + 1
                offset = next(int(i.get("offset", "0")) for i in inputs if i.get("semantic") == "VERTEX")
                p = np.array((prim.findtext(q("p"), namespaces=ns) or "").split(), dtype=np.int64)
                if p.size == 0:
                    continue
                index = p.reshape(-1, stride)[:, offset]
                if kind == "triangles":
                    faces.append(index.reshape(-1, 3))
                    continue
                counts = np.array((prim.findtext(q("vcount"), namespaces=ns) or "").split(), dtype=np.int64)
                if np.all(counts == 3):
                    faces.append(index.reshape(-1, 3))
                    continue
                start = 0
                fans = []
                for n in counts:
                    poly = index[start : start + n]
                    fans += [(poly[0], poly[k], poly[k + 1]) for k in range(1, n - 1)]
                    start += n
                faces.append(np.array(fans, dtype=np.int64).reshape(-1, 3))
        if faces:
            geometries[str(geometry.get("id"))] = (positions, np.concatenate(faces))
    parts_v: list[FloatArray] = []
    parts_f: list[np.ndarray] = []
    count = 0

    def visit(node: ET.Element, transform: FloatArray) -> None:
        nonlocal count
        matrix = node.findtext(q("matrix"), namespaces=ns)
        local = _floats(matrix).reshape(4, 4) if matrix else np.eye(4)
        world = transform @ local
        for instance in node.findall(q("instance_geometry"), ns):
            found = geometries.get(str(instance.get("url", "")).lstrip("#"))
            if found is None:
                continue
            v, f = found
            parts_v.append(v @ world[:3, :3].T + world[:3, 3])
            parts_f.append(f + count)
            count += v.shape[0]
        for child in node.findall(q("node"), ns):
            visit(child, world)

    for scene in root.iter(f"{{{ns['c']}}}visual_scene" if ns["c"] else "visual_scene"):
        for node in scene.findall(q("node"), ns):
            visit(node, np.eye(4))
    if not parts_v:  # no scene: the geometries as they are
        for v, f in geometries.values():
            parts_v.append(v)
            parts_f.append(f + count)
            count += v.shape[0]
    # The up axis is not applied: Baxter's "Y_UP" files are drawn Z-up by their node matrices
    # (as ROS's tools draw them; converting again would lay the torso on its side).
    vertices = np.concatenate(parts_v) * scale if parts_v else np.zeros((0, 3))
    return vertices, (np.concatenate(parts_f) if parts_f else np.zeros((0, 3), dtype=np.int64))


def decimate(vertices: FloatArray, faces: np.ndarray, cell_m: float = CELL_M) -> tuple[FloatArray, np.ndarray]:
    """Vertex clustering: vertices in one grid cell become their mean; triangles that collapse go."""
    if vertices.shape[0] == 0:
        return vertices, faces
    keys = np.floor(vertices / cell_m).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    merged = np.zeros((counts.size, 3))
    np.add.at(merged, cluster, vertices)
    merged /= counts[:, None]
    f = cluster[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)  # one of each triangle
    return merged, f[np.sort(first)]


def _matrix(quat_xyzw: tuple[float, ...] | list[float]) -> FloatArray:
    return quat_to_matrix(quat_xyzw)


def baxter_parts(urdf_text: str, kept_links: set[str], cell_m: float = CELL_M) -> list[MeshPart]:
    """Every drawn link's visual mesh of the (rewritten, visuals kept) URDF, in the frame of the
    kept link that carries it. Meshes that cannot be read are left out (the view draws the rest)."""
    import pybullet as pb

    from control.backends.sim.baxter_urdf import fixed_chain_offset

    robot = ET.fromstring(urdf_text)
    parent: dict[str, str] = {}
    for joint in robot.findall("joint"):
        child, par = joint.find("child"), joint.find("parent")
        if child is not None and par is not None:
            parent[str(child.get("link"))] = str(par.get("link"))
    parts: list[MeshPart] = []
    for link in robot.findall("link"):
        name = str(link.get("name"))
        base_name = name.removeprefix("left_").removeprefix("right_")
        if base_name not in DRAWN:
            continue
        carrier = name
        while carrier not in kept_links and carrier in parent:
            carrier = parent[carrier]
        if carrier not in kept_links:
            continue
        (ox, oy, oz), (qx, qy, qz, qw) = (
            fixed_chain_offset(urdf_text, carrier, name) if carrier != name else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        )
        link_in_carrier = np.eye(4)
        link_in_carrier[:3, :3] = _matrix((qx, qy, qz, qw))
        link_in_carrier[:3, 3] = (ox, oy, oz)
        for k, visual in enumerate(link.findall("visual")):
            mesh = visual.find("geometry/mesh")
            if mesh is None or not mesh.get("filename"):
                continue
            try:
                vertices, faces = _read_thinned(str(mesh.get("filename")), cell_m)
            except (OSError, ET.ParseError, ValueError, KeyError, IndexError):
                continue
            origin = visual.find("origin")
            xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
            rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            scale = [float(v) for v in mesh.get("scale", "1 1 1").split()]
            visual_in_link = np.eye(4)
            visual_in_link[:3, :3] = _matrix(pb.getQuaternionFromEuler(rpy))  # URDF's rpy, as pybullet reads it
            visual_in_link[:3, 3] = xyz
            m = link_in_carrier @ visual_in_link
            v = (vertices * np.asarray(scale)) @ m[:3, :3].T + m[:3, 3]
            parts.append(
                MeshPart(
                    f"{name}_{k}",
                    carrier,
                    v.astype(np.float32),
                    faces.astype(np.int32),
                    COLOURS.get(base_name, ARM_COLOUR),
                )
            )
    return parts


@functools.lru_cache(maxsize=64)
def _read_thinned(path: str, cell_m: float) -> tuple[FloatArray, np.ndarray]:
    return decimate(*read_collada(path), cell_m)
