"""Baxter's meshes for the 3D view: COLLADA read with numpy, thinned, placed on the kept links."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from control.backends.sim.baxter_urdf import (
    BaseGeometry,
    default_baxter_urdf,
    example_robot_data_share,
    rewrite_baxter_urdf,
)
from control.backends.sim.meshes import baxter_parts, decimate, read_collada

# A unit square as one polygon (fanned into two triangles) and a triangle, the square's node
# moved 2 m along x and scaled to centimetres by the file's unit.
DAE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="centimeter" meter="0.01"/><up_axis>Z_UP</up_axis></asset>
  <library_geometries>
    <geometry id="quad"><mesh>
      <source id="quad-pos"><float_array id="qa" count="12">0 0 0 100 0 0 100 100 0 0 100 0</float_array></source>
      <source id="quad-n"><float_array id="qn" count="3">0 0 1</float_array></source>
      <vertices id="quad-v"><input semantic="POSITION" source="#quad-pos"/></vertices>
      <polylist count="1"><input semantic="VERTEX" source="#quad-v" offset="0"/><input
      semantic="NORMAL" source="#quad-n" offset="1"/>
        <vcount>4</vcount><p>0 0 1 0 2 0 3 0</p></polylist>
    </mesh></geometry>
    <geometry id="tri"><mesh>
      <source id="tri-pos"><float_array id="ta" count="9">0 0 0 0 100 0 0 0 100</float_array></source>
      <vertices id="tri-v"><input semantic="POSITION" source="#tri-pos"/></vertices>
      <triangles count="1"><input semantic="VERTEX" source="#tri-v" offset="0"/><p>0 1 2</p></triangles>
    </mesh></geometry>
  </library_geometries>
  <library_visual_scenes><visual_scene id="s">
    <node id="a"><matrix>1 0 0 200 0 1 0 0 0 0 1 0 0 0 0 1</matrix><instance_geometry url="#quad"/></node>
    <node id="b"><instance_geometry url="#tri"/></node>
  </visual_scene></library_visual_scenes>
</COLLADA>
"""


def test_a_collada_file_gives_its_triangles_in_metres_with_the_nodes_transforms(tmp_path: Path) -> None:
    path = tmp_path / "shapes.dae"
    path.write_text(DAE)
    vertices, faces = read_collada(path)
    assert faces.shape == (3, 3)  # the square fanned into two, and the triangle
    np.testing.assert_allclose(vertices[:4], [[2, 0, 0], [3, 0, 0], [3, 1, 0], [2, 1, 0]])
    np.testing.assert_allclose(vertices[4:], [[0, 0, 0], [0, 1, 0], [0, 0, 1]])
    np.testing.assert_array_equal(faces[:2], [[0, 1, 2], [0, 2, 3]])
    # Clustering merges vertices closer than its cell and drops the triangles that collapse.
    near = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    v, f = decimate(near, np.array([[0, 1, 2], [0, 2, 3], [1, 2, 3]]), 0.01)
    assert v.shape[0] == 3
    # The first collapses (two of its corners merged); the third becomes the second, kept once.
    assert f.shape == (1, 3)


def test_baxters_meshes_are_on_the_links_pybullet_keeps_and_thinned_for_a_browser() -> None:
    text = rewrite_baxter_urdf(
        default_baxter_urdf(), example_robot_data_share(), keep_visuals=True, base=BaseGeometry(torso_height_m=0.5)
    )
    import xml.etree.ElementTree as ET

    links = {str(link.get("name")) for link in ET.fromstring(text).findall("link")}
    kept = links - {"torso", "head", "screen"}  # merged into the base chain, as pybullet does
    parts = baxter_parts(text, kept)
    names = {p.name.rsplit("_", 1)[0] for p in parts}
    for side in ("left", "right"):
        for link in (
            "upper_shoulder",
            "lower_shoulder",
            "upper_elbow",
            "lower_elbow",
            "upper_forearm",
            "lower_forearm",
            "wrist",
            "gripper_base_link",
        ):
            assert f"{side}_{link}" in names
    torso = next(p for p in parts if p.name.startswith("torso"))
    assert torso.link not in ("torso",)  # carried by a kept ancestor, at the fixed joints' offset
    assert torso.vertices[:, 2].max() - torso.vertices[:, 2].min() > 0.8  # Baxter's torso stands ~0.9 m
    assert sum(p.faces.shape[0] for p in parts) < 60_000  # ~230 000 triangles in the files
