"""The live 3D view serves its page and holds the scene."""

import urllib.request

import numpy as np

from control.config import BoardConfig
from control.runtime.view import LabView
from control.tasks import make_task


def test_viser_view_serves_its_page_and_its_scene_holds_the_board():
    view = LabView(BoardConfig(), port=0)
    try:
        html = urllib.request.urlopen(f"http://127.0.0.1:{view.port}/", timeout=10).read()
        assert b"<html" in html.lower()
        nodes = view.server.scene._handle_from_node_name
        assert "/board" in nodes
        assert "/robot/base" in nodes
        view.show_task(make_task("translation", "left"))
        assert "/task/start" in nodes
        assert "/task/goal" in nodes
        sent = view.update(np.array([0.1, 0.2, 0.85]), np.array([0.0, 0.0, 0.0, 1.0]), np.array([1.5, 0.0, np.pi]), np.zeros((2, 3)), np.zeros((4, 3)), force=True)
        assert sent
        np.testing.assert_allclose(view.board_node.position, (0.1, 0.2, 0.85))
        view.leader_input.set(roll_nm=2.0)
        assert view.leader_input.get()["roll_nm"] == 2.0
    finally:
        view.stop()
