"""BVH (Biovision hierarchy) reader and forward kinematics, vectorised over frames.

Supported: one ROOT, any number of JOINTs and End Sites, ``CHANNELS`` with any subset and order of
``Xposition Yposition Zposition Xrotation Yrotation Zrotation`` on any joint. Rotation channels are
Euler angles in degrees applied *intrinsically in the order listed* (BVH semantics: for
``Zrotation Xrotation Yrotation`` the local rotation is ``Rz · Rx · Ry``). Position channels replace
the matching component of the joint's ``OFFSET`` (for a root this is the usual root translation; for
rigs such as Bandai-Namco's, which key all six channels on every joint, the keyed positions equal
the offsets).

Forward kinematics: ``G_j = G_parent · R_j`` and ``p_j = p_parent + G_parent · t_j`` with ``t_j`` the
(offset or keyed) local translation. Global rotations are returned as (w, x, y, z) quaternions that
map joint-local coordinates to the BVH world frame.

Every problem with the file raises :class:`SparseposeError` naming the file and the line. Bounds
only a damaged or crafted file exceeds: at most ``MAX_JOINTS`` joints, a frame time of at least
``1 / MAX_RATE_HZ`` seconds, finite offsets and motion values; and before the text is parsed, its
in-memory size (about ``PARSE_BYTES_PER_BYTE`` × the file size: one Python string per number)
is checked against the memory limit of :mod:`sparsepose.core.resources`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core import resources
from sparsepose.core.errors import SparseposeError

_CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_LOOKUP = {c.lower(): c for c in _CHANNEL_NAMES}
MAX_JOINTS = 1024
MAX_RATE_HZ = 10_000.0
PARSE_BYTES_PER_BYTE = 12


@dataclass
class Joint:
    name: str
    parent: int
    offset: np.ndarray  # (3,) in the parent's frame, file units
    channels: list[str]
    channel_start: int  # index of this joint's first channel on a motion line
    line: int  # line of the JOINT/ROOT keyword
    end_site: np.ndarray | None = None  # (3,) offset of an End Site child, if any


@dataclass
class Bvh:
    """A parsed BVH file: hierarchy plus the motion as one (frames, channels) float array."""

    path: str
    joints: list[Joint]
    frame_time: float
    motion: np.ndarray  # (F, C) float64
    first_motion_line: int = 0
    names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.names = [j.name for j in self.joints]

    @property
    def frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def frame_rate(self) -> float:
        return 1.0 / self.frame_time

    @property
    def num_channels(self) -> int:
        return sum(len(j.channels) for j in self.joints)

    @property
    def parents(self) -> list[int]:
        return [j.parent for j in self.joints]

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise SparseposeError(f"{self.path}: no joint named {name!r}") from None

    def children(self, index: int) -> list[int]:
        return [i for i, j in enumerate(self.joints) if j.parent == index]

    def ancestors(self, index: int) -> list[int]:
        """Indices from ``index`` up to the root (inclusive of both)."""
        out = []
        while index >= 0:
            out.append(index)
            index = self.joints[index].parent
        return out

    def signature(self) -> tuple:
        """Hashable description of the skeleton (names, parents, offsets to 0.01 file units)."""
        return tuple((j.name, j.parent, tuple(np.round(j.offset, 2).tolist()), tuple(j.channels)) for j in self.joints)


class _Lines:
    """Token stream over the hierarchy part, remembering line numbers."""

    def __init__(self, path: str, lines: list[str]):
        self.path = path
        self.lines = lines
        self.i = 0

    def next_nonempty(self, what: str) -> tuple[int, list[str]]:
        while self.i < len(self.lines):
            toks = self.lines[self.i].split()
            self.i += 1
            if toks:
                return self.i, toks
        raise SparseposeError(f"{self.path}: line {len(self.lines)}: file ends early (truncated?) while reading {what}")


def _err(path: str, line: int, msg: str) -> SparseposeError:
    return SparseposeError(f"{path}: line {line}: {msg}")


def _floats(path: str, line: int, toks: list[str], n: int, what: str) -> np.ndarray:
    if len(toks) != n:
        raise _err(path, line, f"{what} needs {n} numbers, found {len(toks)}")
    try:
        v = np.array([float(t) for t in toks], dtype=np.float64)
    except ValueError:
        raise _err(path, line, f"{what}: non-numeric value in {' '.join(toks)!r}") from None
    if not np.isfinite(v).all():
        raise _err(path, line, f"{what}: non-finite value (nan/inf) in {' '.join(toks)!r}")
    return v


def read(path: str | Path) -> Bvh:
    """Parse a BVH file. Raises :class:`SparseposeError` (file and line) on any malformed input."""
    path = Path(path)
    try:
        resources.check_memory(PARSE_BYTES_PER_BYTE * path.stat().st_size, f"{path}: parsing this BVH file")
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise SparseposeError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return parse(text, str(path))


def parse(text: str, path: str = "<bvh>") -> Bvh:
    lines = text.splitlines()
    src = _Lines(path, lines)
    ln, toks = src.next_nonempty("the HIERARCHY header")
    if toks[0].upper() != "HIERARCHY":
        raise _err(path, ln, f"expected HIERARCHY, found {toks[0]!r} (not a BVH file?)")
    joints: list[Joint] = []
    stack: list[int] = []  # open joints (index), -2 marks an End Site
    channel_count = 0
    ln, toks = src.next_nonempty("ROOT")
    if toks[0].upper() != "ROOT" or len(toks) < 2:
        raise _err(path, ln, f"expected 'ROOT name', found {' '.join(toks)!r}")
    pending: tuple[str, int, int] | None = (" ".join(toks[1:]), -1, ln)  # name, parent, line
    while True:
        if pending is not None:
            name, parent, jline = pending
            pending = None
            ln, toks = src.next_nonempty(f"joint {name!r}")
            if toks != ["{"]:
                raise _err(path, ln, f"expected '{{' after joint {name!r}, found {' '.join(toks)!r}")
            ln, toks = src.next_nonempty(f"the OFFSET of {name!r}")
            if toks[0].upper() != "OFFSET":
                raise _err(path, ln, f"expected OFFSET for joint {name!r}, found {toks[0]!r}")
            offset = _floats(path, ln, toks[1:], 3, "OFFSET")
            ln, toks = src.next_nonempty(f"the CHANNELS of {name!r}")
            if toks[0].upper() != "CHANNELS":
                raise _err(path, ln, f"expected CHANNELS for joint {name!r}, found {toks[0]!r}")
            try:
                n = int(toks[1])
            except (IndexError, ValueError):
                raise _err(path, ln, "CHANNELS needs a count and channel names") from None
            names = toks[2:]
            if len(names) != n:
                raise _err(path, ln, f"CHANNELS says {n} channels but names {len(names)}")
            chans = []
            for c in names:
                if c.lower() not in _CHANNEL_LOOKUP:
                    raise _err(path, ln, f"unknown channel {c!r}; expected one of {', '.join(_CHANNEL_NAMES)}")
                chans.append(_CHANNEL_LOOKUP[c.lower()])
            if len(set(chans)) != len(chans):
                raise _err(path, ln, f"repeated channel in {' '.join(names)!r}")
            if len(joints) >= MAX_JOINTS:
                raise _err(path, jline, f"more than {MAX_JOINTS} joints in the hierarchy")
            joints.append(Joint(name, parent, offset, chans, channel_count, jline))
            channel_count += n
            stack.append(len(joints) - 1)
        ln, toks = src.next_nonempty("the joint hierarchy")
        kw = toks[0].upper()
        if kw == "JOINT":
            if not stack or stack[-1] < 0:
                raise _err(path, ln, "JOINT outside of a joint block")
            if len(toks) < 2:
                raise _err(path, ln, "JOINT needs a name")
            pending = (" ".join(toks[1:]), stack[-1], ln)
        elif kw == "END":
            if not stack or stack[-1] < 0:
                raise _err(path, ln, "End Site outside of a joint block")
            owner = stack[-1]
            ln, toks = src.next_nonempty("an End Site")
            if toks != ["{"]:
                raise _err(path, ln, f"expected '{{' after End Site, found {' '.join(toks)!r}")
            ln, toks = src.next_nonempty("the OFFSET of an End Site")
            if toks[0].upper() != "OFFSET":
                raise _err(path, ln, f"expected OFFSET in End Site, found {toks[0]!r}")
            joints[owner].end_site = _floats(path, ln, toks[1:], 3, "OFFSET")
            ln, toks = src.next_nonempty("the end of an End Site")
            if toks != ["}"]:
                raise _err(path, ln, f"expected '}}' closing the End Site, found {' '.join(toks)!r}")
        elif kw == "}":
            if not stack:
                raise _err(path, ln, "unbalanced '}'")
            stack.pop()
            if not stack:
                break
        elif kw == "MOTION":
            raise _err(path, ln, f"MOTION before the hierarchy is closed ({len(stack)} unclosed '{{')")
        else:
            raise _err(path, ln, f"unexpected {toks[0]!r} in the hierarchy")
    # MOTION header
    ln, toks = src.next_nonempty("MOTION")
    if toks[0].upper() == "ROOT":
        raise _err(path, ln, "multiple roots are not supported")
    if toks[0].upper() != "MOTION":
        raise _err(path, ln, f"expected MOTION, found {toks[0]!r}")
    ln, toks = src.next_nonempty("the Frames: line")
    if len(toks) != 2 or toks[0].lower() != "frames:":
        raise _err(path, ln, f"expected 'Frames: N', found {' '.join(toks)!r}")
    try:
        n_frames = int(toks[1])
        if n_frames < 0:
            raise ValueError
    except ValueError:
        raise _err(path, ln, f"frame count {toks[1]!r} is not a non-negative integer") from None
    ln, toks = src.next_nonempty("the Frame Time: line")
    if len(toks) != 3 or toks[0].lower() != "frame" or toks[1].lower() != "time:":
        raise _err(path, ln, f"expected 'Frame Time: seconds', found {' '.join(toks)!r}")
    try:
        frame_time = float(toks[2])
    except ValueError:
        frame_time = float("nan")
    if not np.isfinite(frame_time) or frame_time < 1.0 / MAX_RATE_HZ:
        raise _err(
            path,
            ln,
            f"frame time {toks[2]!r} is not a number of seconds >= {1.0 / MAX_RATE_HZ:g} "
            f"(at most {MAX_RATE_HZ:g} frames per second)",
        )
    first = src.i  # 0-based index of the first motion line
    motion = _parse_motion(path, lines, first, n_frames, channel_count)
    return Bvh(path, joints, frame_time, motion, first_motion_line=first + 1)


def _parse_motion(path: str, lines: list[str], first: int, n_frames: int, n_channels: int) -> np.ndarray:
    body = lines[first:]
    # Drop trailing blank lines; blank lines inside the motion block are an error (frame count).
    end = len(body)
    while end > 0 and not body[end - 1].strip():
        end -= 1
    body = body[:end]
    if len(body) < n_frames:
        last = first + len(body)
        raise _err(
            path, max(last, first),
            f"file ends after {len(body)} of {n_frames} motion frames (truncated file or wrong 'Frames:' count)",
        )  # fmt: skip
    if len(body) > n_frames:
        raise _err(
            path, first + n_frames + 1,
            f"more motion lines than the {n_frames} frames the header declares ({len(body)} lines)",
        )  # fmt: skip
    tokens: list[str] = []
    for k, line in enumerate(body):
        toks = line.split()
        if len(toks) != n_channels:
            raise _err(
                path, first + k + 1, f"motion line has {len(toks)} values, the hierarchy has {n_channels} channels"
            )
        tokens.extend(toks)
    try:
        data = np.array(tokens, dtype=np.float64)
    except ValueError:
        for k, line in enumerate(body):
            for t in line.split():
                try:
                    float(t)
                except ValueError:
                    raise _err(path, first + k + 1, f"non-numeric value {t!r} on a motion line") from None
        raise  # pragma: no cover
    data = data.reshape(n_frames, n_channels)
    if not np.isfinite(data).all():
        k = int(np.argwhere(~np.isfinite(data))[0][0])
        raise _err(path, first + k + 1, "non-finite value (nan/inf) on a motion line")
    return data


# -- forward kinematics ----------------------------------------------------------------------------
def _axis_matrices(axis: str, rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(rad), np.sin(rad)
    m = np.zeros(rad.shape + (3, 3))
    i = "xyz".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def local_matrices(bvh: Bvh, joints: list[int], motion: np.ndarray) -> np.ndarray:
    """(F, len(joints), 3, 3) local rotation matrices, joints grouped by channel order."""
    out = np.broadcast_to(np.eye(3), (motion.shape[0], len(joints), 3, 3)).copy()
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    for n, i in enumerate(joints):
        j = bvh.joints[i]
        rot = [(k, c[0].lower()) for k, c in enumerate(j.channels) if c.endswith("rotation")]
        if not rot:
            continue
        seq = "".join(a for _, a in rot)
        g = groups.setdefault(seq, ([], []))
        g[0].append(n)
        g[1].append([j.channel_start + k for k, _ in rot])
    for seq, (slots, cols) in groups.items():
        ang = np.radians(motion[:, np.array(cols)])  # (F, m, len(seq))
        m = _axis_matrices(seq[0], ang[..., 0])
        for a in range(1, len(seq)):
            m = m @ _axis_matrices(seq[a], ang[..., a])
        out[:, slots] = m
    return out


def forward_kinematics(
    bvh: Bvh, joints: list[int] | None = None, frames: slice | None = None, rest: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Global rotations (F, J, 4) and positions (F, J, 3) of the joints, in file units.

    ``joints``: compute only these (and their ancestors); others are left as NaN. ``rest``: the
    rest pose (all channels zero, offsets only), returned with F = 1.
    """
    n = len(bvh.joints)
    need = sorted(range(n) if joints is None else {a for i in joints for a in bvh.ancestors(i)})
    if rest:
        motion = np.zeros((1, bvh.num_channels))
    else:
        motion = bvh.motion if frames is None else bvh.motion[frames]
    nf = motion.shape[0]
    slot = {i: k for k, i in enumerate(need)}
    R = local_matrices(bvh, need, motion)
    G = np.empty_like(R)
    P = np.empty((nf, len(need), 3))
    for k, i in enumerate(need):  # parents precede children in file order
        j = bvh.joints[i]
        t = np.broadcast_to(j.offset, (nf, 3)) if rest else _translation(j, motion)
        if j.parent < 0:
            G[:, k] = R[:, k]
            P[:, k] = t
        else:
            pk = slot[j.parent]
            G[:, k] = G[:, pk] @ R[:, k]
            P[:, k] = P[:, pk] + np.einsum("fab,fb->fa", G[:, pk], t)
    rot = np.full((nf, n, 4), np.nan)
    pos = np.full((nf, n, 3), np.nan)
    rot[:, need] = qt.from_matrix(G)
    pos[:, need] = P
    return rot, pos


def _translation(j: Joint, motion: np.ndarray) -> np.ndarray:
    t = np.broadcast_to(j.offset, (motion.shape[0], 3))
    keyed = [(k, c) for k, c in enumerate(j.channels) if c.endswith("position")]
    if not keyed:
        return t
    t = t.copy()
    for k, c in keyed:
        t[:, "XYZ".index(c[0])] = motion[:, j.channel_start + k]
    return t


def end_site_positions(bvh: Bvh, rot: np.ndarray, pos: np.ndarray, index: int) -> np.ndarray | None:
    """(F, 3) position of the End Site of joint ``index`` (None if it has none)."""
    e = bvh.joints[index].end_site
    if e is None:
        return None
    return pos[:, index] + qt.rotate(rot[:, index], e)
