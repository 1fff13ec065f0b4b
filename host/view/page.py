"""The page: a viser server with one skeleton per track, playback controls, an error plot and figures.

viser serves its bundled web client (no page of our own) and mirrors the scene to every browser
over a websocket. Each track is a frame node ``/<track>`` holding its bones (line segments in the
track's colour) and joints (points coloured by per-joint error, :func:`.skeleton.error_colours`;
the truth's joints are white). Side by side, track ``k`` sits ``SPACING_M * k`` metres to the
subject's right; overlaid, all share the origin.
"""

from __future__ import annotations

import contextlib
import errno
import io
import socket
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import skeleton

SPACING_M = 1.0
PLOT_SECONDS = 10.0


def check_port(host: str, port: int) -> None:
    """Fail clearly when ``host:port`` cannot be listened on (viser would silently move to the next port)."""
    if port == 0:
        return
    if not 1 <= port <= 65535:
        raise SparseposeError(f"--port {port} must be 1..65535 (or 0 for any free port)")
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise SparseposeError(
                    f"port {port} on {host} is already in use; pick another --port (or --port 0 for any free one)"
                ) from exc
            raise SparseposeError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc


class TrackNodes:
    """The scene nodes of one track."""

    def __init__(self, server, name: str, colour: tuple[int, int, int], index: int) -> None:
        self.name, self.index = name, index
        self.frame = server.scene.add_frame(f"/{name}", show_axes=False)
        zero = np.zeros((skeleton.N_POINTS, 3))
        self.bones = server.scene.add_line_segments(
            f"/{name}/bones", skeleton.bone_segments(zero), colour, thickness=0.025
        )
        self.joints = server.scene.add_point_cloud(
            f"/{name}/joints",
            zero.astype(np.float32),
            np.tile(np.asarray(colour, np.uint8) // 2, (skeleton.N_POINTS, 1)),
            point_size=0.055,
            point_shape="circle",
            precision="float32",
        )
        self.frame.visible = False
        self.wanted = True

    def show(self, pos: np.ndarray, errors_cm: np.ndarray | None) -> None:
        if not np.all(np.isfinite(pos)):
            return
        self.bones.points = skeleton.bone_segments(pos)
        self.joints.points = np.asarray(pos, dtype=np.float32)
        if errors_cm is not None:
            self.joints.colors = skeleton.error_colours(errors_cm)
        if self.wanted and not self.frame.visible:
            self.frame.visible = True

    def place(self, side_by_side: bool) -> None:
        self.frame.position = (0.0, -SPACING_M * self.index if side_by_side else 0.0, 0.0)


class ViewPage:
    """The server, the scene and the controls; every method is safe to call from the render loop."""

    def __init__(
        self,
        host: str,
        port: int,
        title: str,
        tracks: Sequence[tuple[str, tuple[int, int, int]]],
        frames: int,
        lift_m: float,
        seekable: bool,
        plot_title: str = "mean joint position error vs truth (cm)",
        plot_names: Sequence[str] | None = None,
        player: bool = True,
    ) -> None:
        """``plot_names``: the curves of the plot (default: every track but the truth); ``player``:
        the frame and speed sliders (a live tap has no frames to seek)."""
        import viser

        check_port(host, port)
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own banner even when not verbose
            self.server = viser.ViserServer(host=host, port=port, label="sparsepose view", verbose=False)
        if port and self.server.get_port() != port:  # lost a race for the port between the check and the bind
            self.server.stop()
            raise SparseposeError(f"port {port} on {host} is already in use; pick another --port")
        self.host, self.port = host, self.server.get_port()
        s = self.server
        s.scene.set_up_direction("+z")
        s.scene.add_grid("/ground", width=6.0, height=6.0, cell_size=0.5, position=(0.0, 0.0, 0.0))
        s.initial_camera.position = (3.6, -1.2 * (len(tracks) - 1) * SPACING_M / 2 + 1.4, 1.6)
        s.initial_camera.look_at = (0.0, -(len(tracks) - 1) * SPACING_M / 2, 0.9)
        self.root = s.scene.add_frame("/tracks", show_axes=False, position=(0.0, 0.0, lift_m))
        self.tracks = {name: TrackNodes(s, f"tracks/{name}", colour, k) for k, (name, colour) in enumerate(tracks)}
        names = [n for n, _ in tracks]
        plotted = [n for n in names if n != "truth"] if plot_names is None else list(plot_names)
        self._build_gui(title, names, frames, seekable, plot_title, plotted, player)

    # -- controls -------------------------------------------------------------------------------
    def _build_gui(
        self,
        title: str,
        names: list[str],
        frames: int,
        seekable: bool,
        plot_title: str,
        estimates: list[str],
        player: bool,
    ) -> None:
        g = self.server.gui
        self.title = g.add_markdown(title)
        self.error = g.add_markdown("", visible=False)
        self.playing = True
        self.play = g.add_button("Pause", icon=None)
        self.play.on_click(lambda _: self._toggle())
        self.seek_to: int | None = None
        self.frame: Any = None
        self.speed: Any = None
        if player:
            self.frame = g.add_slider(
                "frame", min=0, max=max(frames - 1, 1), step=1, initial_value=0, disabled=not seekable
            )
            self.frame.on_update(self._on_seek)
            self.speed = g.add_slider("speed", min=0.25, max=2.0, step=0.25, initial_value=1.0, disabled=not seekable)
        self.side = g.add_checkbox("side by side", initial_value=True)
        self.side.on_update(lambda _: self.place())
        for name in names:
            box = g.add_checkbox(f"show {name}", initial_value=True)
            box.on_update(self._visibility_handler(name))
        self.plot_names = estimates
        from .sources import COLOURS

        series: list[Any] = [{"label": "t (s)"}]
        series += [
            {"label": f"{n} (cm)", "stroke": "#{:02x}{:02x}{:02x}".format(*COLOURS[n]), "width": 2} for n in estimates
        ]
        self.plot: Any = None  # no estimates (the truth alone, a live tap without --model): no plot
        if estimates:
            self.plot = g.add_uplot(
                tuple(np.zeros(2) for _ in series),
                tuple(series),
                title=plot_title,
                scales={"x": {"time": False}},
                aspect=1.6,
            )
        self.link = g.add_markdown("", visible=False)
        self.status = g.add_markdown("")
        self.place()

    def _toggle(self) -> None:
        self.playing = not self.playing
        self.play.label = "Pause" if self.playing else "Play"

    def _on_seek(self, event) -> None:
        if event.client is not None:  # a person moved the slider (our own updates have no client)
            self.seek_to = int(event.target.value)

    def _visible(self, name: str, on: bool) -> None:
        nodes = self.tracks[name]
        nodes.wanted = on
        nodes.frame.visible = on

    def place(self) -> None:
        for nodes in self.tracks.values():
            nodes.place(bool(self.side.value))

    # -- content --------------------------------------------------------------------------------
    def _visibility_handler(self, name: str) -> Callable[[Any], None]:
        """The ``show NAME`` checkbox's handler (one closure per source)."""
        return lambda event: self._visible(name, event.target.value)

    def show(self, name: str, pos: np.ndarray, errors_cm: np.ndarray | None) -> None:
        self.tracks[name].show(pos, errors_cm)

    def set_frame(self, index: int) -> None:
        if self.frame is None:
            return
        self.frame.value = int(index)  # Any now (optional slider); viser sets it

    def set_error(self, message: str | None) -> None:
        if message:
            self.error.content = f"**error:** {message}"
            self.error.visible = True
        else:
            self.error.visible = False

    def set_status(self, text: str) -> None:
        self.status.content = text

    def set_link(self, text: str) -> None:
        self.link.content = text
        self.link.visible = True

    def set_plot(self, t: np.ndarray, curves: dict[str, np.ndarray]) -> None:
        if not self.plot_names or len(t) < 2:
            return
        self.plot.data = (
            np.asarray(t, dtype=np.float64),
            *(np.asarray(curves[n], dtype=np.float64) for n in self.plot_names),
        )

    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def close(self) -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()
