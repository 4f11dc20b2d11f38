"""The live 3D view (viser): the arena, the task's floor marks, the board, Baxter, the hands.

viser runs its own web server on its own thread and port; the console embeds it as an iframe.
Updates come from the control loop at most ``max_hz`` times a second (viser keeps only the newest
pose per node anyway).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from time import monotonic
from typing import Any

import numpy as np

from control.config import BoardConfig
from control.geometry import quat_from_yaw, quat_to_matrix, wxyz
from control.humans.interactive import LeaderInput
from control.tasks import Task
from control.types import FloatArray

ARENA_M = (4.9, 5.1)
STAND_BACK_M = 0.42
WALL_COLOURS = {"green": (60, 170, 90), "orange": (240, 140, 40), "purple": (140, 80, 180)}


class LabView:
    """A viser scene of the lab. ``port=0`` picks a free port; read it from :attr:`port`."""

    def __init__(
        self,
        board: BoardConfig,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        max_hz: float = 30.0,
        leader_input: LeaderInput | None = None,
    ) -> None:
        import viser

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = int(self.server.get_port())
        self.board = board
        self.period = 1.0 / max_hz
        self._last = -math.inf
        self.trail: deque[tuple[float, float, float]] = deque(maxlen=200)
        self.leader_input = leader_input or LeaderInput()
        # Seen from the side, a little above: the leader on the left, Baxter on the right.
        self.server.initial_camera.position = (0.3, 3.1, 2.9)
        self.server.initial_camera.look_at = (0.3, 0.0, 0.75)
        scene = self.server.scene
        scene.add_grid("/floor", width=ARENA_M[0], height=ARENA_M[1], cell_size=0.25, section_size=1.0)
        half_x, half_y = ARENA_M[0] / 2, ARENA_M[1] / 2
        walls = [
            ("green", (half_x, 0.0), (0.05, ARENA_M[1])),
            ("orange", (0.0, half_y), (ARENA_M[0], 0.05)),
            ("purple", (-half_x, 0.0), (0.05, ARENA_M[1])),
        ]
        for colour, (x, y), (dx, dy) in walls:
            scene.add_box(
                f"/arena/wall_{colour}", color=WALL_COLOURS[colour], dimensions=(dx, dy, 0.6), position=(x, y, 0.3)
            )
        self.board_node = scene.add_box(
            "/board",
            color=(194, 153, 107),
            dimensions=(board.length_m, board.width_m, board.thickness_m),
            position=(0.0, 0.0, 0.85),
        )
        self.base_node = scene.add_box(
            "/robot/base", color=(90, 90, 100), dimensions=(0.84, 0.62, 0.30), position=(1.5, 0.0, 0.15)
        )
        self.torso_node = scene.add_box(
            "/robot/torso", color=(170, 30, 30), dimensions=(0.3, 0.45, 0.5), position=(1.5, 0.0, 0.55)
        )
        self.hand_nodes = [
            scene.add_icosphere(f"/human/hand_{i}", radius=0.05, color=(240, 200, 160), position=(0.0, 0.0, 0.8))
            for i in range(2)
        ]
        # The leader as a figure behind its handles: torso, head, legs, and arms to the hands.
        self.torso_human = scene.add_box(
            "/human/torso", color=(60, 90, 150), dimensions=(0.22, 0.40, 0.58), position=(0.0, 0.0, 1.2)
        )
        self.head_human = scene.add_icosphere(
            "/human/head", radius=0.11, color=(240, 200, 160), position=(0.0, 0.0, 1.65)
        )
        self.legs_human = scene.add_box(
            "/human/legs", color=(50, 55, 70), dimensions=(0.18, 0.32, 0.88), position=(0.0, 0.0, 0.45)
        )
        self.arms_human: Any = None
        self.replaying: tuple[str, float] | None = None  # (trial, time) the view shows, between trials
        self.mesh_nodes: list[tuple[Any, int]] = []  # Baxter's meshes and their carrier link
        self.mesh_carriers: list[str] = []
        self.arm_node: Any = None
        self.trail_node: Any = None
        self.task_nodes: list[Any] = []
        self._add_gui()
        # The live updates are drawn on a thread of the view's own: the loop hands over the newest
        # state (the newest wins) and never waits for viser (about 0.9 ms a drawn frame, measured
        # 2026-12-24, half of the 500 Hz loop's tick). The scene is changed under ``_lock`` alone.
        self._lock = threading.RLock()
        self._pending: tuple[Any, ...] | None = None
        self._wake = threading.Event()
        self._running = True
        self.draw_errors = 0
        self._drawer = threading.Thread(target=self._draw_loop, name="viser-view", daemon=True)
        self._drawer.start()

    def _add_gui(self) -> None:
        gui = self.server.gui
        # The console embeds this view: its panel starts small and closed, over the scene's corner.
        gui.configure_theme(control_layout="floating", control_width="small", show_logo=False, show_share_button=False)
        with gui.add_folder("Drive the leader (real-time sim)", expand_by_default=False):
            sliders = {
                "lateral_push_n": gui.add_slider("Lateral push (N, + = left)", -40.0, 40.0, 0.5, 0.0),
                "anterior_push_n": gui.add_slider("Anterior push (N)", -40.0, 40.0, 0.5, 0.0),
                "roll_nm": gui.add_slider("Roll cue tau_x (N·m)", -6.0, 6.0, 0.1, 0.0),
                "twist_nm": gui.add_slider("Twist tau_z (N·m)", -10.0, 10.0, 0.1, 0.0),
            }
            release = gui.add_button("Let go")
        for key, slider in sliders.items():

            def on_update(_: Any, key: str = key, slider: Any = slider) -> None:
                self.leader_input.set(**{key: float(slider.value)})

            slider.on_update(on_update)

        def on_release(_: Any) -> None:
            for key, slider in sliders.items():
                slider.value = 0.0  # type: ignore[misc]  # viser handles accept assignment
                self.leader_input.set(**{key: 0.0})

        release.on_click(on_release)
        self.sliders = sliders

    def show_task(self, task: Task) -> None:
        """Floor marks: arrows for a translation's start and end, crosses for a rotation's."""
        with self._lock:
            for node in self.task_nodes:
                node.remove()
            self.task_nodes = []
            self.trail.clear()
            scene = self.server.scene
            for name, pose, colour in (("start", task.start, (240, 140, 40)), ("goal", task.goal, (60, 170, 90))):
                x, y, yaw = pose
                c, s = math.cos(yaw), math.sin(yaw)
                if task.kind == "rotation":
                    r = 0.3
                    segs = np.array(
                        [
                            [[x - r * c, y - r * s, 0.005], [x + r * c, y + r * s, 0.005]],
                            [[x + r * s, y - r * c, 0.005], [x - r * s, y + r * c, 0.005]],
                        ]
                    )
                else:
                    half = self.board.width_m / 2
                    tip = (x - s * half, y + c * half)
                    tail = (x + s * half, y - c * half)
                    segs = np.array(
                        [
                            [[tail[0], tail[1], 0.005], [tip[0], tip[1], 0.005]],
                            [[x - c * 0.6, y - s * 0.6, 0.005], [x + c * 0.6, y + s * 0.6, 0.005]],
                        ]
                    )
                self.task_nodes.append(
                    scene.add_line_segments(f"/task/{name}", points=segs, colors=colour, thickness=0.03)
                )

    def due(self) -> bool:
        """Whether the next :meth:`update` will be sent (it is rate-limited): the heavier parts
        of the scene (the arms) are computed only then."""
        return monotonic() - self._last >= self.period

    def update(
        self,
        board_position: FloatArray,
        board_quat_xyzw: FloatArray,
        base_pose: FloatArray | None,
        hands: FloatArray | None,
        arm_points: FloatArray | None = None,
        *,
        link_frames: tuple[FloatArray, FloatArray] | None = None,
        force: bool = False,
    ) -> bool:
        """Move the scene to the newest state; returns whether it was taken (rate-limited unless
        ``force``). Taken live, it is drawn on the view's own thread; ``force`` (a replayed pose,
        between trials) draws it before returning."""
        now = monotonic()
        if not force and now - self._last < self.period:
            return False
        self._last = now
        snapshot = (
            np.array(board_position, dtype=float),
            np.array(board_quat_xyzw, dtype=float),
            None if base_pose is None else np.array(base_pose, dtype=float),
            None if hands is None else np.array(hands, dtype=float),
            None if arm_points is None else np.array(arm_points, dtype=float),
            None if link_frames is None else (np.array(link_frames[0]), np.array(link_frames[1])),
        )
        if force:
            with self._lock:
                self._pending = None
                self._draw(*snapshot)
        else:
            self._pending = snapshot
            self._wake.set()
        return True

    def _draw_loop(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if not self._running:
                return
            with self._lock:
                snapshot, self._pending = self._pending, None
                if snapshot is None:
                    continue
                try:
                    self._draw(*snapshot)
                except Exception:  # the view is a view: a frame it cannot draw is skipped, counted
                    self.draw_errors += 1

    def _draw(
        self,
        board_position: FloatArray,
        board_quat_xyzw: FloatArray,
        base_pose: FloatArray | None,
        hands: FloatArray | None,
        arm_points: FloatArray | None,
        link_frames: tuple[FloatArray, FloatArray] | None,
    ) -> None:
        qx, qy, qz, qw = (float(v) for v in board_quat_xyzw)
        with self.server.atomic():
            self.board_node.position = np.asarray(board_position, dtype=float)
            self.board_node.wxyz = (qw, qx, qy, qz)
            if base_pose is not None:
                x, y, yaw = (float(v) for v in base_pose)
                self.base_node.position = (x, y, 0.15)
                self.base_node.wxyz = wxyz(quat_from_yaw(yaw))
                self.torso_node.position = (x + 0.1 * math.cos(yaw), y + 0.1 * math.sin(yaw), 0.55)
                self.torso_node.wxyz = wxyz(quat_from_yaw(yaw))
            if hands is not None:
                for node, p in zip(self.hand_nodes, hands, strict=False):
                    node.position = np.asarray(p, dtype=float)
                self._leader_figure(np.asarray(hands, dtype=float), 2.0 * math.atan2(qz, qw))
            if link_frames is not None and self.mesh_nodes:
                positions, quats = link_frames
                for node, k in self.mesh_nodes:
                    node.position = positions[k]
                    x, y, z, w = (float(v) for v in quats[k])
                    node.wxyz = (w, x, y, z)
                    node.visible = True
                self.torso_node.visible = False  # the box stood in for the torso in a replay
                self.replaying = None
            elif arm_points is not None and len(arm_points) >= 2:
                segs = np.stack([arm_points[:-1], arm_points[1:]], axis=1)
                if self.arm_node is None:
                    self.arm_node = self.server.scene.add_line_segments(
                        "/robot/arms", points=segs, colors=(170, 30, 30), thickness=0.04
                    )
                else:
                    self.arm_node.points = segs
                    self.arm_node.visible = True
                self.replaying = None
            self.trail.append((float(board_position[0]), float(board_position[1]), 0.01))
            if len(self.trail) >= 2:
                pts = np.array(self.trail)
                segs = np.stack([pts[:-1], pts[1:]], axis=1)
                if self.trail_node is None:
                    self.trail_node = self.server.scene.add_line_segments(
                        "/board_trail", points=segs, colors=(40, 120, 220), thickness=0.015
                    )
                else:
                    self.trail_node.points = segs

    def set_robot_meshes(self, parts: list[Any]) -> None:
        """Draw Baxter from its meshes (:func:`control.backends.sim.meshes.baxter_parts`), in place of
        the torso box and the line arms; :meth:`update` moves them with ``link_frames``."""
        with self._lock:
            if self.mesh_nodes or not parts:
                return
            scene = self.server.scene
            self.mesh_carriers = sorted({p.link for p in parts})
            for part in parts:
                node = scene.add_mesh_simple(
                    f"/robot/mesh/{part.name}",
                    vertices=part.vertices,
                    faces=part.faces,
                    color=part.colour,
                    flat_shading=False,
                )
                self.mesh_nodes.append((node, self.mesh_carriers.index(part.link)))
            self.torso_node.visible = False
            if self.arm_node is not None:
                self.arm_node.visible = False

    def show_replay(
        self,
        board_position: FloatArray,
        board_quat_xyzw: FloatArray,
        base_pose: FloatArray | None,
        trial_id: str,
        t: float,
    ) -> None:
        """A recorded trial's pose at ``t`` (between trials): the board, the base and a torso box,
        the leader's hands on the handles and its figure. Baxter's arms and meshes are hidden (the
        file holds its joint angles, not where its links were); the next live update shows them."""
        with self._lock:
            qx, qy, qz, qw = (float(v) for v in board_quat_xyzw)
            rot = quat_to_matrix((qx, qy, qz, qw))
            hands = np.asarray(board_position, dtype=float) + self.board.handle_points_b(-1) @ rot.T
            if self.arm_node is not None:
                self.arm_node.visible = False
            for node, _ in self.mesh_nodes:  # where Baxter's links were is not in the file
                node.visible = False
            self.torso_node.visible = True
            self.replaying = (trial_id, t)
            self.update(
                np.asarray(board_position, dtype=float),
                np.asarray(board_quat_xyzw, dtype=float),
                base_pose,
                hands,
                None,
                force=True,
            )

    def _leader_figure(self, hands: FloatArray, yaw: float) -> None:
        """The person stands ``STAND_BACK_M`` behind the middle of its hands, facing the board."""
        c, s = math.cos(yaw), math.sin(yaw)
        mid = hands.mean(axis=0)
        x, y = float(mid[0]) - STAND_BACK_M * c, float(mid[1]) - STAND_BACK_M * s
        facing = wxyz(quat_from_yaw(yaw))
        for node, z in ((self.torso_human, 1.2), (self.head_human, 1.65), (self.legs_human, 0.45)):
            node.position = (x, y, z)
            node.wxyz = facing
        # Shoulders at the torso's top corners (left first, as the handles are); each elbow below
        # the middle of its arm.
        shoulders = np.array([[x - s * 0.2, y + c * 0.2, 1.42], [x + s * 0.2, y - c * 0.2, 1.42]])
        segs = []
        for shoulder, hand in zip(shoulders, hands, strict=True):
            elbow = (shoulder + hand) / 2.0 - np.array([0.0, 0.0, 0.12])
            segs += [[shoulder, elbow], [elbow, hand]]
        points = np.array(segs, dtype=float)
        if self.arms_human is None:
            self.arms_human = self.server.scene.add_line_segments(
                "/human/arms", points=points, colors=(240, 200, 160), thickness=0.06
            )
        else:
            self.arms_human.points = points

    def stop(self) -> None:
        self._running = False
        self._wake.set()
        self._drawer.join(timeout=2.0)
        self.server.stop()
