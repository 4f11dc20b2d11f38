"""Baxter URDF from ``example-robot-data``, rewritten for the lab.

The package ships ``robots/baxter_description/urdf/baxter.urdf`` whose mesh paths start with
``package://example-robot-data/``. pybullet knows no ROS packages, so the paths are rewritten to
absolute ones. The rewrite also adapts the model to the lab:

* the pedestal is removed and a planar chain (prismatic x, prismatic y, revolute yaw) is put
  under Baxter's ``base`` link: it stands for the holonomic mecanum base, whose wheels are
  modelled kinematically in :mod:`control.backends.sim.mecanum`;
* joints that the study never moves (head pan, gripper fingers) become fixed, so the solver
  carries only the 3 base and 14 arm degrees of freedom;
* collision geometry is dropped (the arms touch nothing; the board is held by constraints) and
  visual meshes are kept only when asked for (GUI, viser), which makes loading and stepping fast.
"""

from __future__ import annotations

import importlib.metadata
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from control.errors import ComanipError

PACKAGE_PREFIX = "package://example-robot-data/"
BAXTER_RELATIVE = "robots/baxter_description/urdf/baxter.urdf"
ARM_JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
BASE_JOINTS = ("base_x", "base_y", "base_yaw")
FROZEN_JOINTS = (
    "head_pan",
    "l_gripper_l_finger_joint",
    "l_gripper_r_finger_joint",
    "r_gripper_l_finger_joint",
    "r_gripper_r_finger_joint",
)


class RobotModelError(ComanipError):
    """The robot description cannot be found or read."""


def example_robot_data_share() -> Path:
    """Return the ``share/example-robot-data`` folder of the installed package.

    Raises:
        RobotModelError: the package is not installed.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise RobotModelError("example-robot-data is not installed (pip install example-robot-data)") from exc
    return Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data")))


def default_baxter_urdf() -> Path:
    """Path of the Baxter URDF shipped by example-robot-data."""
    return example_robot_data_share() / BAXTER_RELATIVE


@dataclass(frozen=True)
class BaseGeometry:
    """Where Baxter's ``base`` link sits on the mecanum platform.

    Attributes:
        torso_height_m: height of Baxter's ``base`` frame above the floor.
        platform_size_m: visual box of the mecanum platform (length, width, height).
    """

    torso_height_m: float = 0.93
    platform_size_m: tuple[float, float, float] = (0.84, 0.62, 0.30)


def _inertial(parent: ET.Element, mass: float, inertia: float) -> None:
    node = ET.SubElement(parent, "inertial")
    ET.SubElement(node, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(node, "mass", value=repr(mass))
    i = repr(inertia)
    ET.SubElement(node, "inertia", ixx=i, iyy=i, izz=i, ixy="0", ixz="0", iyz="0")


def _link(robot: ET.Element, name: str, mass: float = 0.01, inertia: float = 1e-4) -> ET.Element:
    link = ET.SubElement(robot, "link", name=name)
    _inertial(link, mass, inertia)
    return link


def _joint(
    robot: ET.Element, name: str, kind: str, parent: str, child: str, xyz: str = "0 0 0", axis: str | None = None
) -> None:
    joint = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(joint, "origin", xyz=xyz, rpy="0 0 0")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    if axis is not None:
        ET.SubElement(joint, "axis", xyz=axis)
        if kind == "prismatic":
            ET.SubElement(joint, "limit", lower="-100", upper="100", effort="1e6", velocity="10")


def rewrite_baxter_urdf(source: Path, share: Path, *, keep_visuals: bool, base: BaseGeometry) -> str:
    """Return the lab's version of the Baxter URDF as XML text.

    Args:
        source: the original ``baxter.urdf``.
        share: the folder that ``package://example-robot-data/`` stands for.
        keep_visuals: keep visual meshes (GUI or 3D view) or drop them (headless, faster).
        base: where Baxter sits on the mecanum platform.

    Raises:
        RobotModelError: the file is missing, not XML, or not a Baxter description.
    """
    try:
        tree = ET.parse(source)
    except FileNotFoundError as exc:
        raise RobotModelError(f"robot model not found: {source}") from exc
    except (ET.ParseError, OSError) as exc:
        raise RobotModelError(f"robot model {source} is unreadable: {exc}") from exc
    robot = tree.getroot()
    links = {link.get("name") for link in robot.findall("link")}
    needed = {"base", "left_gripper", "right_gripper"} | {
        f"{s}_{j}" for s in ("left", "right") for j in ("upper_shoulder", "wrist")
    }
    missing = needed - links
    if robot.tag != "robot" or missing:
        raise RobotModelError(f"robot model {source} is not a Baxter description (missing links: {sorted(missing)})")

    for link in robot.findall("link"):
        for tag in ("collision",) if keep_visuals else ("collision", "visual"):
            for node in link.findall(tag):
                link.remove(node)
        for mesh in link.iter("mesh"):
            name = mesh.get("filename", "")
            if name.startswith(PACKAGE_PREFIX):
                mesh.set("filename", str(share / name[len(PACKAGE_PREFIX) :]))
    for link in robot.findall("link"):
        if link.get("name") == "base" and link.find("inertial") is None:
            _inertial(link, 0.01, 1e-4)
    for joint in robot.findall("joint"):
        if joint.get("name") in FROZEN_JOINTS:
            joint.set("type", "fixed")
        if joint.get("name") == "pedestal_fixed":
            robot.remove(joint)
    for link in robot.findall("link"):
        if link.get("name") == "pedestal":
            robot.remove(link)

    _link(robot, "world_anchor")
    _link(robot, "base_x_link")
    _link(robot, "base_y_link")
    platform = _link(robot, "mecanum_platform", mass=60.0, inertia=5.0)
    if keep_visuals:
        length, width, height = base.platform_size_m
        visual = ET.SubElement(platform, "visual")
        ET.SubElement(visual, "origin", xyz=f"0 0 {height / 2}", rpy="0 0 0")
        geometry = ET.SubElement(visual, "geometry")
        ET.SubElement(geometry, "box", size=f"{length} {width} {height}")
        material = ET.SubElement(visual, "material", name="platform_gray")
        ET.SubElement(material, "color", rgba="0.35 0.35 0.38 1")
    _joint(robot, "base_x", "prismatic", "world_anchor", "base_x_link", axis="1 0 0")
    _joint(robot, "base_y", "prismatic", "base_x_link", "base_y_link", axis="0 1 0")
    _joint(robot, "base_yaw", "continuous", "base_y_link", "mecanum_platform", axis="0 0 1")
    _joint(robot, "platform_to_baxter", "fixed", "mecanum_platform", "base", xyz=f"0 0 {base.torso_height_m}")
    # pybullet takes the first link without a parent as the root: put the anchor first.
    anchor = robot.findall("link")[-4]
    robot.remove(anchor)
    robot.insert(0, anchor)
    return ET.tostring(robot, encoding="unicode")


Pose = tuple[tuple[float, float, float], tuple[float, float, float, float]]


def fixed_chain_offset(urdf_text: str, ancestor: str, descendant: str) -> Pose:
    """Pose of ``descendant``'s frame in ``ancestor``'s frame along a chain of fixed joints.

    pybullet merges fixed links (``URDF_MERGE_FIXED_LINKS``), so frames such as ``left_gripper``
    disappear from the loaded body; this recovers them from the joint origins.

    Raises:
        RobotModelError: no chain of fixed joints joins the two links.
    """
    import pybullet as pb

    robot = ET.fromstring(urdf_text)
    parent_of: dict[str, ET.Element] = {}
    for joint in robot.findall("joint"):
        child = joint.find("child")
        if child is not None:
            parent_of[str(child.get("link"))] = joint
    chain: list[ET.Element] = []
    link = descendant
    while link != ancestor:
        found = parent_of.get(link)
        if found is None or found.get("type") != "fixed":
            raise RobotModelError(f"no fixed chain from {ancestor} to {descendant}")
        chain.append(found)
        parent = found.find("parent")
        link = str(parent.get("link")) if parent is not None else ""
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    for joint in reversed(chain):
        origin = joint.find("origin")
        xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
        rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
        pos, quat = pb.multiplyTransforms(pos, quat, xyz, pb.getQuaternionFromEuler(rpy))
    return (tuple(pos), tuple(quat))  # type: ignore[return-value]
