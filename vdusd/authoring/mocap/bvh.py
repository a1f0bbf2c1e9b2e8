"""BVH motion capture files: a parser, forward kinematics and a writer (book §6.2).

A BVH file has a HIERARCHY (one or several ``ROOT`` joints, nested ``JOINT`` blocks, ``End
Site`` leaves, each with an ``OFFSET`` from its parent in the file's length unit and, except
end sites, a ``CHANNELS`` list) and a MOTION section (``Frames: N``, ``Frame Time: SECONDS``,
then N rows of one value per channel, in hierarchy order).

Conventions (the Biovision convention most exporters follow; the test writes its own FK):

* Channels are any subset of ``Xposition Yposition Zposition Xrotation Yrotation Zrotation``, in
  any order, on any joint. A joint's local translation is ``OFFSET + (Xposition, Yposition,
  Zposition)`` (missing position channels are 0); its local rotation is the product of the
  rotation channels in the order listed, each about the parent-space axis after the previous
  ones (intrinsic), in degrees: ``Zrotation Xrotation Yrotation`` is ``Rz · Rx · Ry`` acting on
  column vectors. Translation is applied after rotation: ``p_parent = R p_local + t``.
* The rest pose is every channel 0 (offsets only, no rotation).
* Frames are counted from 1 (frame k is row k of MOTION).

Matrices returned here are row-vector 4×4 transforms (USD's convention: ``p_parent = p_local @
M``, translation in the last row). Everything is vectorised over frames (one loop over joints).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vdusd.errors import VdError

__all__ = ["CHANNELS", "Bvh", "BvhJoint", "parse_bvh", "read_bvh", "write_bvh"]

CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
"""The channel names a BVH file may use (each at most once per joint)."""
_AXIS = {"X": 0, "Y": 1, "Z": 2}


@dataclass(frozen=True)
class BvhJoint:
    """One joint of a BVH hierarchy: its name as written, its parent's index (-1 for a ROOT),
    its OFFSET (3,) in the file's unit, its channels in file order and whether it is an End
    Site (no channels; named ``<parent>_end`` here)."""

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...] = ()
    end_site: bool = False


@dataclass
class Bvh:
    """A parsed BVH file: joints (parents before children, as in the file), frame time in
    seconds, motion (F, C) float64 (C = the sum of the joints' channel counts, in joint order)
    and the file it came from (for messages)."""

    joints: list[BvhJoint]
    frame_time: float
    motion: np.ndarray
    file: str | None = None
    _starts: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        counts = np.array([len(j.channels) for j in self.joints], dtype=np.int64)
        self._starts = np.concatenate([[0], np.cumsum(counts)])
        self.motion = np.asarray(self.motion, dtype=np.float64).reshape(-1, int(counts.sum()))

    # -- shape -----------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        """Number of frames F."""
        return int(self.motion.shape[0])

    @property
    def num_channels(self) -> int:
        """Number of channels per frame C."""
        return int(self._starts[-1])

    @property
    def names(self) -> list[str]:
        """Joint names as written in the file (end sites ``<parent>_end``)."""
        return [j.name for j in self.joints]

    @property
    def parents(self) -> np.ndarray:
        """Parent index of every joint (J,), -1 for roots."""
        return np.array([j.parent for j in self.joints], dtype=np.int64)

    @property
    def fps(self) -> float:
        """Frames per second, 1 / frame time."""
        return 1.0 / self.frame_time

    def channel_values(self, joint: int, frames: np.ndarray | None = None) -> np.ndarray:
        """The joint's channel values (F, n) for `frames` (0-based row indices, default all)."""
        rows = self.motion if frames is None else self.motion[np.asarray(frames)]
        return rows[:, self._starts[joint]:self._starts[joint + 1]]

    # -- kinematics ------------------------------------------------------------------------
    def local_transforms(self, frames: np.ndarray | None = None) -> np.ndarray:
        """Row-vector local transforms (F, J, 4, 4) of `frames` (0-based rows, default all):
        rotation from the rotation channels in file order, translation OFFSET + positions."""
        n = self.num_frames if frames is None else len(np.asarray(frames).reshape(-1))
        out = np.zeros((n, len(self.joints), 4, 4))
        out[..., 3, 3] = 1.0
        for j, joint in enumerate(self.joints):
            values = self.channel_values(j, frames)
            t = np.tile(joint.offset, (n, 1))
            rot_axes, rot_cols = [], []
            for c, name in enumerate(joint.channels):
                if name.endswith("position"):
                    t[:, _AXIS[name[0]]] += values[:, c]
                else:
                    rot_axes.append(name[0])
                    rot_cols.append(c)
            if rot_axes:
                R = Rotation.from_euler("".join(rot_axes), values[:, rot_cols],
                                        degrees=True).as_matrix()
                out[:, j, :3, :3] = np.swapaxes(R, -1, -2)
            else:
                out[:, j, :3, :3] = np.eye(3)
            out[:, j, 3, :3] = t
        return out

    def rest_local(self) -> np.ndarray:
        """Row-vector local rest transforms (J, 4, 4): the offsets, no rotation."""
        out = np.tile(np.eye(4), (len(self.joints), 1, 1))
        out[:, 3, :3] = np.array([j.offset for j in self.joints])
        return out

    def world_transforms(self, frames: np.ndarray | None = None) -> np.ndarray:
        """Row-vector world transforms (F, J, 4, 4) of `frames` (forward kinematics)."""
        local = self.local_transforms(frames)
        world = np.empty_like(local)
        for j, p in enumerate(self.parents):
            world[:, j] = local[:, j] if p < 0 else local[:, j] @ world[:, p]
        return world


# -- parsing -----------------------------------------------------------------------------------

_TOKEN = re.compile(r"\S+")


def _fail(message: str, file: str | None, line: int | None = None) -> VdError:
    where = f"line {line}: " if line else ""
    return VdError(f"{where}{message}", file=file)


def _number(text: str, what: str, file: str | None, line: int) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _fail(f"{what} {text!r} is not a number", file, line) from None
    if not math.isfinite(value):
        raise _fail(f"{what} is {text!r}, expected a finite number", file, line)
    return value


def parse_bvh(text: str, *, file: str | os.PathLike[str] | None = None) -> Bvh:
    """Parse BVH text (module doc for the conventions). VdError naming the file and line for a
    bad hierarchy (unbalanced braces, a JOINT outside a ROOT, a missing OFFSET, an End Site
    with channels, repeated joint names, no MOTION), unknown or repeated channels, a frame
    count or row lengths that do not match the data, a frame time that is not > 0, and NaN or
    infinite values."""
    fname = None if file is None else str(file)
    head = text.split("MOTION", 1)[0]
    newlines = np.flatnonzero(np.frombuffer(head.encode("utf-32-le"), dtype=np.uint32) == 10)
    matches = list(_TOKEN.finditer(head))
    lines_of = np.searchsorted(newlines, [m.start() for m in matches]) + 1
    tokens = [(m.group(0), int(n)) for m, n in zip(matches, lines_of, strict=True)]
    if not tokens or tokens[0][0] != "HIERARCHY":
        raise _fail("bad hierarchy: expected the file to start with HIERARCHY", fname,
                    tokens[0][1] if tokens else 1)
    if "MOTION" not in text:
        raise _fail("bad hierarchy: no MOTION section", fname)
    joints: list[BvhJoint] = []
    names: set[str] = set()
    stack: list[int] = []  # open joint indices
    i = 1
    n = len(tokens)

    def need(k: int, what: str) -> None:
        if i + k > n:
            raise _fail(f"bad hierarchy: the file ends inside {what}", fname, tokens[-1][1])

    while i < n:
        tok, line = tokens[i]
        if tok in ("ROOT", "JOINT"):
            need(2, tok)
            if tok == "JOINT" and not stack:
                raise _fail("bad hierarchy: JOINT outside any ROOT block", fname, line)
            if tok == "ROOT" and stack:
                raise _fail("bad hierarchy: ROOT inside another joint's block", fname, line)
            name = tokens[i + 1][0]
            if name in names:
                raise _fail(f"bad hierarchy: joint name {name!r} is repeated", fname, line)
            if tokens[i + 2][0] != "{":
                raise _fail(f"bad hierarchy: expected '{{' after {tok} {name}", fname, line)
            i += 3
            need(4, f"joint {name}")
            if tokens[i][0] != "OFFSET":
                raise _fail(f"bad hierarchy: joint {name} has no OFFSET", fname, tokens[i][1])
            offset = np.array([_number(tokens[i + k][0], f"OFFSET of {name}", fname,
                                       tokens[i + k][1]) for k in (1, 2, 3)])
            i += 4
            channels: tuple[str, ...] = ()
            if i < n and tokens[i][0] == "CHANNELS":
                need(2, f"the CHANNELS of {name}")
                count_text, cline = tokens[i + 1]
                if not count_text.isdigit():
                    raise _fail(f"CHANNELS count {count_text!r} of joint {name} is not a "
                                "whole number", fname, cline)
                count = int(count_text)
                need(2 + count, f"the CHANNELS of {name}")
                channels = tuple(t for t, _ in tokens[i + 2:i + 2 + count])
                for c, (t, cl) in enumerate(tokens[i + 2:i + 2 + count]):
                    if t not in CHANNELS:
                        raise _fail(f"unknown channel {t!r} of joint {name} (expected one of "
                                    f"{' '.join(CHANNELS)})", fname, cl)
                    if t in channels[:c]:
                        raise _fail(f"channel {t} of joint {name} is repeated", fname, cl)
                i += 2 + count
            names.add(name)
            joints.append(BvhJoint(name, stack[-1] if stack else -1, offset, channels))
            stack.append(len(joints) - 1)
        elif tok == "End":
            need(2, "End Site")
            if not stack:
                raise _fail("bad hierarchy: End Site outside any joint", fname, line)
            if tokens[i + 1][0] != "Site" or tokens[i + 2][0] != "{":
                raise _fail("bad hierarchy: expected 'End Site {'", fname, line)
            i += 3
            need(5, "End Site")
            if tokens[i][0] != "OFFSET":
                raise _fail("bad hierarchy: End Site has no OFFSET", fname, tokens[i][1])
            parent = joints[stack[-1]].name
            offset = np.array([_number(tokens[i + k][0], f"End Site OFFSET of {parent}", fname,
                                       tokens[i + k][1]) for k in (1, 2, 3)])
            i += 4
            if tokens[i][0] == "CHANNELS":
                raise _fail(f"bad hierarchy: the End Site of {parent} has CHANNELS (an End "
                            "Site has none)", fname, tokens[i][1])
            if tokens[i][0] != "}":
                raise _fail(f"bad hierarchy: expected '}}' closing the End Site of {parent}, "
                            f"found {tokens[i][0]!r}", fname, tokens[i][1])
            i += 1
            end = f"{parent}_end"
            while end in names:
                end += "_"
            names.add(end)
            joints.append(BvhJoint(end, stack[-1], offset, (), end_site=True))
        elif tok == "}":
            if not stack:
                raise _fail("bad hierarchy: '}' closes no joint", fname, line)
            stack.pop()
            i += 1
        else:
            raise _fail(f"bad hierarchy: unexpected {tok!r} (expected ROOT, JOINT, End Site "
                        "or '}')", fname, line)
    if stack:
        raise _fail(f"bad hierarchy: joint {joints[stack[-1]].name} is not closed by '}}' "
                    "before MOTION", fname, tokens[-1][1])
    if not joints:
        raise _fail("bad hierarchy: no ROOT joint", fname)
    motion_at = text.index("MOTION", sum(len(t) for t, _ in tokens[:1]))
    motion_line = text.count("\n", 0, motion_at) + 1
    lines = text[motion_at:].splitlines()[1:]
    body = [(k + motion_line + 1, s) for k, s in enumerate(lines) if s.strip()]
    m_frames = re.fullmatch(r"\s*Frames:\s*(\S+)\s*", body[0][1]) if body else None
    if not m_frames or not m_frames.group(1).isdigit():
        raise _fail("MOTION must be followed by 'Frames: N' with a whole number N", fname,
                    body[0][0] if body else motion_line)
    frames = int(m_frames.group(1))
    m_time = re.fullmatch(r"\s*Frame\s+Time:\s*(\S+)\s*", body[1][1]) if len(body) > 1 else None
    if not m_time:
        raise _fail("'Frames:' must be followed by 'Frame Time: SECONDS'", fname,
                    body[1][0] if len(body) > 1 else body[0][0])
    frame_time = _number(m_time.group(1), "Frame Time", fname, body[1][0])
    if frame_time <= 0:
        raise _fail(f"Frame Time {frame_time!r} must be > 0 seconds", fname, body[1][0])
    rows = body[2:]
    channels = sum(len(j.channels) for j in joints)
    if len(rows) != frames:
        raise _fail(f"frame count does not match the data: 'Frames: {frames}' but the MOTION "
                    f"section holds {len(rows)} rows", fname, body[0][0])
    if frames == 0:
        raise _fail("'Frames: 0': the capture has no frames (expected at least one)", fname,
                    body[0][0])
    for line, row in rows:
        got = len(row.split())
        if got != channels:
            raise _fail(f"frame {line - rows[0][0] + 1} has {got} values, expected {channels} "
                        "(one per channel of the hierarchy)", fname, line)
    try:
        motion = np.array(" ".join(r for _, r in rows).split(), dtype=np.float64)
    except ValueError as exc:
        raise _fail(f"MOTION holds a value that is not a number ({exc})", fname,
                    rows[0][0]) from None
    motion = motion.reshape(frames, channels)
    bad = ~np.isfinite(motion)
    if bad.any():
        f, c = (int(x) for x in np.argwhere(bad)[0])
        starts = np.cumsum([0] + [len(j.channels) for j in joints])
        j = int(np.searchsorted(starts, c, side="right") - 1)
        raise _fail(f"frame {f + 1}, channel {joints[j].channels[c - starts[j]]} of joint "
                    f"{joints[j].name} is {float(motion[f, c])}, expected a finite number", fname,
                    rows[f][0])
    return Bvh(joints, frame_time, motion, fname)


def read_bvh(path: str | os.PathLike[str]) -> Bvh:
    """Parse the BVH file at `path` (:func:`parse_bvh`); VdError when it cannot be read."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise VdError("BVH file does not exist", file=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise VdError(f"cannot read the BVH file: {exc}", file=str(p)) from None
    return parse_bvh(text, file=p)


# -- writing -----------------------------------------------------------------------------------

def _fmt(x: float) -> str:
    """Shortest text that parses back to the same float64 (``repr``), without '-0'."""
    return repr(float(x)) if x != 0 else "0"


def write_bvh(bvh: Bvh) -> str:
    """BVH text of `bvh` (tab-indented; values in their shortest exact decimal form, so parsing
    the text gives the same offsets, frame time and motion bit for bit)."""
    out = ["HIERARCHY"]
    children: dict[int, list[int]] = {}
    for j, joint in enumerate(bvh.joints):
        children.setdefault(joint.parent, []).append(j)

    def emit(j: int, depth: int) -> None:
        joint, pad = bvh.joints[j], "\t" * depth
        off = " ".join(_fmt(v) for v in joint.offset)
        if joint.end_site:
            out.extend([f"{pad}End Site", f"{pad}{{", f"{pad}\tOFFSET {off}", f"{pad}}}"])
            return
        out.append(f"{pad}{'ROOT' if joint.parent < 0 else 'JOINT'} {joint.name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {off}")
        if joint.channels:
            out.append(f"{pad}\tCHANNELS {len(joint.channels)} {' '.join(joint.channels)}")
        for c in children.get(j, []):
            emit(c, depth + 1)
        out.append(f"{pad}}}")

    for root in children.get(-1, []):
        emit(root, 0)
    out += ["MOTION", f"Frames: {bvh.num_frames}", f"Frame Time: {_fmt(bvh.frame_time)}"]
    out += [" ".join(_fmt(v) for v in row) for row in bvh.motion]
    return "\n".join(out) + "\n"
