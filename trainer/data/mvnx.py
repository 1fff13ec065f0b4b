"""Xsens MVN XML export (MVNX) reader, versions 4.x (``pos_s`` points) and 2018+ (``pos_b``).

The file is streamed with ``defusedxml``'s :func:`iterparse` with DTDs forbidden (so no entity
is ever expanded: no "billion laughs", no external references); each ``<frame>`` is read and
then cleared, so large recordings do not build a whole tree in memory. Before parsing, the
memory the frames may need (at most about the file size as float64) is checked against the
limit of :mod:`sparsepose.core.resources`; numbers must be finite, counts bounded. MVN frames are already the
sparsepose convention (x forward, y left, z up; every segment frame coincides with the world frame
in the N-pose), so segment orientations (w, x, y, z quaternions) are used as they are.

Read: segments and their points, sensors, per-frame segment ``orientation`` and ``position``,
``sensorOrientation``, the calibration frames (``type="npose"``, ``"tpose"``, ``"identity"``,
``"tpose-isb"``), frame rate. Offsets: the position of a segment's proximal joint point in its
parent segment's point list (segment frame = N-pose world frame); leaf ends: ``pTopOfHead``,
``p*TopOfHand``, ``p*Toe``.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import defusedxml
import defusedxml.ElementTree as SafeET
import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core import resources
from sparsepose.core.body import JOINTS, NUM_SEGMENTS, PARENTS, REFERENCE_ENDS, REFERENCE_OFFSETS, SEGMENTS
from sparsepose.core.errors import SparseposeError

_END_POINTS = {"Head": "pTopOfHead", "RightHand": "pRightTopOfHand", "LeftHand": "pLeftTopOfHand",
               "RightToe": "pRightToe", "LeftToe": "pLeftToe"}  # fmt: skip


@dataclass
class Mvnx:
    path: str
    version: str  # MVN software version, e.g. "4.2.4" or "2019.0.0"
    frame_rate: float
    segments: list[str]
    points: dict[str, dict[str, np.ndarray]]  # segment -> point label -> (3,) in segment frame
    sensors: list[str]
    orientation: np.ndarray  # (F, S, 4) normal frames
    position: np.ndarray  # (F, S, 3)
    sensor_orientation: np.ndarray | None  # (F, n_sensors, 4) or None
    calibration: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # type -> arrays
    comment: str = ""

    @property
    def frames(self) -> int:
        return int(self.orientation.shape[0])

    def segment_order(self) -> list[int]:
        """Index into the file's segment list for each model segment."""
        missing = [s for s in SEGMENTS if s not in self.segments]
        if missing:
            raise SparseposeError(f"{self.path}: MVNX lacks segments {', '.join(missing)}")
        return [self.segments.index(s) for s in SEGMENTS]

    def model_quat(self) -> np.ndarray:
        return self.orientation[:, self.segment_order()]

    def to_model(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """Orientations with identity = N-pose, pelvis positions, offsets, ends and notes.

        MVN exports differ in the arm convention: in some (MVN 2018+) a segment orientation of
        identity has the arm *lateral* (T-pose), in others (MVN 4.x) *down* (N-pose); the segment
        points are given in the T-pose frame in both. The convention is detected from the data (the
        elbow seen from the upper arm) and T-pose arm frames are turned into N-pose ones:
        ``q_N = q_T * A`` with ``A = Rx(-90 deg)`` (right) / ``Rx(+90 deg)`` (left).
        """
        notes: list[str] = []
        order = self.segment_order()
        q = np.array(self.orientation[:, order], dtype=np.float64)
        x = np.array(self.position[:, order], dtype=np.float64)
        off_pts, ends, pnotes = self._point_offsets()
        has_pos = self.frames > 0 and bool(np.any(x != 0.0))
        for side, sign in (("Right", -1.0), ("Left", 1.0)):
            ua, fa, hand = (SEGMENTS.index(side + p) for p in ("UpperArm", "ForeArm", "Hand"))
            A = qt.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(90.0 * sign))
            pts_lateral = abs(off_pts[fa][1]) > abs(off_pts[fa][2])
            if has_pos:
                v = np.mean(qt.rotate(qt.conjugate(q[:, ua]), x[:, fa] - x[:, ua]), axis=0)
                lateral = abs(v[1]) > abs(v[2])
            else:
                lateral = pts_lateral
            if lateral:
                q[:, [ua, fa, hand]] = qt.multiply(q[:, [ua, fa, hand]], A)
                notes.append(f"{side.lower()} arm: T-pose segment convention converted to N-pose")
            if pts_lateral:
                Ai = qt.conjugate(A)
                off_pts[fa] = qt.rotate(Ai, off_pts[fa])
                off_pts[hand] = qt.rotate(Ai, off_pts[hand])
                ends[hand] = qt.rotate(Ai, ends[hand])
        if has_pos:
            offsets = np.zeros((NUM_SEGMENTS, 3))
            for i in range(1, NUM_SEGMENTS):
                p = PARENTS[i]
                offsets[i] = np.mean(qt.rotate(qt.conjugate(q[:, p]), x[:, i] - x[:, p]), axis=0)
        else:
            offsets = off_pts
            notes.extend(pnotes)
        q = qt.canonical(qt.normalize(q))
        return q.astype(np.float32), x[:, 0].astype(np.float32), offsets, ends, notes

    def _point_offsets(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Offsets and ends from the segment points (in the points' own frame convention)."""
        notes: list[str] = []
        off = np.zeros((NUM_SEGMENTS, 3))
        for i in range(1, NUM_SEGMENTS):
            parent, joint = SEGMENTS[PARENTS[i]], JOINTS[i - 1]
            pts = self.points.get(parent, {})
            alt = joint.replace("T4Shoulder", "C7Shoulder")  # MVN 4.x name
            if joint in pts or alt in pts:
                off[i] = pts[joint if joint in pts else alt]
            else:
                off[i] = REFERENCE_OFFSETS[i]
                notes.append(f"{joint} not among the {parent} points; reference offset used")
        ends = np.zeros((NUM_SEGMENTS, 3))
        for s, label in _END_POINTS.items():
            pts = self.points.get(s, {})
            i = SEGMENTS.index(s)
            ends[i] = pts[label] if label in pts else REFERENCE_ENDS[i]
        return off, ends, notes


#: Bounds only a damaged or crafted file exceeds (MVN records 23 segments at 60..240 Hz).
MAX_SEGMENTS = 256
MAX_RATE_HZ = 10_000.0


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _vec(path: str, elem: ET.Element, what: str, line: int | None) -> np.ndarray:
    where = f"line {line}: " if line else ""
    try:
        v = np.array((elem.text or "").split(), dtype=np.float64)
    except ValueError:
        raise SparseposeError(f"{path}: {where}non-numeric value in <{what}>") from None
    if not np.isfinite(v).all():
        raise SparseposeError(f"{path}: {where}non-finite value (NaN or infinity) in <{what}>")
    return v


class _LineTracker:
    """A file wrapper that knows the line of the last byte handed to the parser."""

    def __init__(self, fh):
        self.fh = fh
        self.line = 1

    def read(self, n: int = -1) -> bytes:
        data = self.fh.read(n if n and n > 0 else 1 << 16)
        self.line += data.count(b"\n")
        return data


def read(path: str | Path) -> Mvnx:
    path = Path(path)
    p = str(path)
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise SparseposeError(f"{path}: cannot read ({exc.strerror or exc})") from None
    with fh:
        resources.check_memory(2 * os.fstat(fh.fileno()).st_size, f"{p}: reading this MVNX file")
        tracker = _LineTracker(fh)
        try:
            return _parse(p, tracker)
        except ET.ParseError as exc:
            line = exc.position[0] if exc.position else tracker.line
            msg = getattr(exc, "msg", str(exc))
            raise SparseposeError(f"{p}: line {line}: malformed MVNX XML ({msg})") from None
        except defusedxml.DefusedXmlException as exc:
            raise SparseposeError(
                f"{p}: line {tracker.line}: MVNX files must not contain DTDs or entity declarations "
                f"({type(exc).__name__})"
            ) from None
        except (LookupError, ValueError) as exc:  # e.g. an unknown encoding in the XML declaration
            raise SparseposeError(f"{p}: line {tracker.line}: unreadable MVNX XML ({str(exc)[:200]})") from None


def _parse(p: str, tracker: _LineTracker) -> Mvnx:
    version = ""
    rate = None
    comment = ""
    segments: list[str] = []
    points: dict[str, dict[str, np.ndarray]] = {}
    sensors: list[str] = []
    orient: list[np.ndarray] = []
    pos: list[np.ndarray] = []
    sens: list[np.ndarray] = []
    calib: dict[str, dict[str, np.ndarray]] = {}
    cur_segment: str | None = None
    cur_point: str | None = None
    saw_root = False
    n_frames_seen = 0
    for event, elem in SafeET.iterparse(tracker, events=("start", "end"), forbid_dtd=True):
        tag = _local(elem.tag)
        if event == "start":
            if tag == "mvnx":
                saw_root = True
            elif tag == "segment":
                cur_segment = elem.get("label")
                if cur_segment is None:
                    raise SparseposeError(f"{p}: line {tracker.line}: <segment> without a label")
                segments.append(cur_segment)
                if len(segments) > MAX_SEGMENTS:
                    raise SparseposeError(f"{p}: line {tracker.line}: more than {MAX_SEGMENTS} segments")
                points[cur_segment] = {}
            elif tag == "point":
                cur_point = elem.get("label")
            elif tag == "subject":
                fr = elem.get("frameRate")
                if fr is not None:
                    try:
                        rate = float(fr)
                    except ValueError:
                        raise SparseposeError(f"{p}: line {tracker.line}: frameRate {fr!r} is not a number") from None
            elif tag == "mvn":
                version = elem.get("version", "")
            continue
        # end events
        if tag in ("pos_s", "pos_b") and cur_segment is not None and cur_point is not None:
            v = _vec(p, elem, tag, tracker.line)
            if v.shape != (3,):
                raise SparseposeError(f"{p}: line {tracker.line}: point {cur_point!r} needs 3 numbers")
            points[cur_segment][cur_point] = v
        elif tag == "point":
            cur_point = None
        elif tag == "segment":
            cur_segment = None
        elif tag == "sensor" and elem.get("label"):
            sensors.append(elem.get("label", ""))
        elif tag == "comment" and not comment:
            comment = (elem.text or "").strip()
        elif tag == "frame":
            kind = elem.get("type", "normal")
            n_frames_seen += 1
            data = {}
            for child in elem:
                ct = _local(child.tag)
                if ct in ("orientation", "position", "sensorOrientation"):
                    data[ct] = _vec(p, child, ct, tracker.line)
            ns = len(segments)
            if "orientation" not in data:
                raise SparseposeError(f"{p}: line {tracker.line}: frame {elem.get('index', '?')} has no <orientation>")
            q = data["orientation"]
            if q.size != 4 * ns:
                raise SparseposeError(
                    f"{p}: line {tracker.line}: frame {elem.get('index', kind)}: <orientation> has {q.size} "
                    f"numbers, expected {4 * ns} for {ns} segments"
                )
            x = data.get("position", np.zeros(3 * ns))
            if x.size != 3 * ns:
                raise SparseposeError(
                    f"{p}: line {tracker.line}: frame {elem.get('index', kind)}: <position> has {x.size} "
                    f"numbers, expected {3 * ns}"
                )
            if kind == "normal":
                orient.append(q.reshape(ns, 4))
                pos.append(x.reshape(ns, 3))
                so = data.get("sensorOrientation")
                if so is not None and sensors and so.size == 4 * len(sensors):
                    sens.append(so.reshape(len(sensors), 4))
            else:
                calib[kind] = {"orientation": q.reshape(ns, 4), "position": x.reshape(ns, 3)}
            elem.clear()
    if not saw_root:
        raise SparseposeError(f"{p}: not an MVNX file (no <mvnx> root element)")
    if not segments:
        raise SparseposeError(f"{p}: MVNX file has no <segments>")
    if rate is None or not np.isfinite(rate) or not 0 < rate <= MAX_RATE_HZ:
        raise SparseposeError(f"{p}: MVNX file has no valid frameRate (0 < rate <= {MAX_RATE_HZ:g} Hz) on <subject>")
    ns = len(segments)
    o = np.stack(orient) if orient else np.zeros((0, ns, 4))
    norms = np.linalg.norm(o, axis=-1)
    if o.size and not np.all(np.abs(norms - 1) < 1e-2):
        f, s = np.argwhere(~(np.abs(norms - 1) < 1e-2))[0]
        raise SparseposeError(f"{p}: frame {f}: segment {segments[s]}: orientation is not a unit quaternion")
    return Mvnx(
        path=p, version=version, frame_rate=float(rate), segments=segments, points=points,
        sensors=sensors, orientation=o, position=np.stack(pos) if pos else np.zeros((0, ns, 3)),
        sensor_orientation=np.stack(sens) if sens and len(sens) == len(orient) else None,
        calibration=calib, comment=comment,
    )  # fmt: skip
