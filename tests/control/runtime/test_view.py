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
        sent = view.update(
            np.array([0.1, 0.2, 0.85]),
            np.array([0.0, 0.0, 0.0, 1.0]),
            np.array([1.5, 0.0, np.pi]),
            np.zeros((2, 3)),
            np.zeros((4, 3)),
            force=True,
        )
        assert sent
        np.testing.assert_allclose(view.board_node.position, (0.1, 0.2, 0.85))
        view.leader_input.set(roll_nm=2.0)
        assert view.leader_input.get()["roll_nm"] == 2.0
    finally:
        view.stop()


def test_a_replayed_pose_moves_the_board_and_the_leaders_hands_and_hides_the_arms_until_live_again():
    view = LabView(BoardConfig(), port=0)
    try:
        view.update(
            np.array([0.0, 0.0, 0.85]),
            np.array([0.0, 0.0, 0.0, 1.0]),
            np.array([1.5, 0.0, np.pi]),
            np.zeros((2, 3)),
            np.ones((4, 3)),
            force=True,
        )
        assert view.arm_node.visible
        yaw = 0.3
        quat = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
        view.show_replay(np.array([0.4, -0.2, 0.86]), quat, np.array([2.0, -0.1, np.pi + yaw]), "t1", 3.0)
        np.testing.assert_allclose(view.board_node.position, (0.4, -0.2, 0.86))
        np.testing.assert_allclose(view.base_node.position[:2], (2.0, -0.1))
        # The hands on the leader's handles: the board's -X end, turned with the board.
        hands = np.array([node.position for node in view.hand_nodes])
        c, s = np.cos(yaw), np.sin(yaw)
        handles = BoardConfig().handle_points_b(-1)
        expected = np.array([0.4, -0.2, 0.86]) + handles @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        np.testing.assert_allclose(hands, expected, atol=1e-9)
        assert not view.arm_node.visible
        assert view.replaying == ("t1", 3.0)
        view.update(
            np.array([0.0, 0.0, 0.85]),
            np.array([0.0, 0.0, 0.0, 1.0]),
            None,
            np.zeros((2, 3)),
            np.ones((4, 3)),
            force=True,
        )
        assert view.arm_node.visible
        assert view.replaying is None
    finally:
        view.stop()


def test_baxters_meshes_replace_its_boxes_and_lines_and_move_with_its_links():
    from control.backends.sim.meshes import MeshPart

    cube = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float32) * 0.1
    parts = [
        MeshPart("a", "left_wrist", cube, np.array([[0, 1, 2], [0, 1, 3]], dtype=np.int32), (200, 0, 0)),
        MeshPart("b", "base", cube, np.array([[0, 2, 3]], dtype=np.int32), (60, 60, 60)),
    ]
    view = LabView(BoardConfig(), port=0)
    try:
        view.set_robot_meshes(parts)
        assert view.mesh_carriers == ["base", "left_wrist"]
        assert not view.torso_node.visible
        frames = (np.array([[1.0, 0.0, 0.0], [0.5, 0.2, 0.9]]), np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0]]))
        view.update(
            np.array([0.0, 0.0, 0.85]),
            np.array([0.0, 0.0, 0.0, 1.0]),
            None,
            np.zeros((2, 3)),
            None,
            link_frames=frames,
            force=True,
        )
        wrist = next(node for node, k in view.mesh_nodes if view.mesh_carriers[k] == "left_wrist")
        np.testing.assert_allclose(wrist.position, (0.5, 0.2, 0.9))
        np.testing.assert_allclose(wrist.wxyz, (0.0, 0.0, 0.0, 1.0))
        view.show_replay(np.array([0.0, 0.0, 0.85]), np.array([0.0, 0.0, 0.0, 1.0]), None, "t", 1.0)
        assert not wrist.visible  # where the links were is not in a trial file
        assert view.torso_node.visible
        view.update(
            np.array([0.0, 0.0, 0.85]),
            np.array([0.0, 0.0, 0.0, 1.0]),
            None,
            np.zeros((2, 3)),
            None,
            link_frames=frames,
            force=True,
        )
        assert wrist.visible  # live again
        assert not view.torso_node.visible
    finally:
        view.stop()


def test_a_live_update_is_drawn_on_the_views_own_thread_and_the_newest_state_wins():
    """The loop hands the state over and goes on; the view's thread draws the newest it has."""
    import time

    view = LabView(BoardConfig(), port=0)
    try:
        quat = np.array([0.0, 0.0, 0.0, 1.0])
        for k in range(5):
            view._last = -np.inf  # each one due
            assert view.update(np.array([0.1 * k, 0.0, 0.85]), quat, None, np.zeros((2, 3)))
        deadline = time.monotonic() + 5.0
        while tuple(view.board_node.position) != (0.4, 0.0, 0.85) and time.monotonic() < deadline:
            time.sleep(0.01)
        np.testing.assert_allclose(view.board_node.position, (0.4, 0.0, 0.85))
        assert view.draw_errors == 0
        assert not view.update(np.array([9.0, 0.0, 0.85]), quat, None, None)  # within the rate limit: not taken
    finally:
        view.stop()
    assert not view._drawer.is_alive()
