"""Auxiliary targets read from the demonstrations alone: where the task is, without the simulator.

The sim-only auxiliary head (``policy.aux_object_weight``) asks the image features to say where
the task objects are, from ``data/object_state``, which no real recording has. The demonstrations
themselves point at the objects: where the expert closes the gripper is where the object was, and
where the tool point goes next is where the task is. Every store has the commanded tool point
(``data/action[:, :3]``, robot base frame) and the fingers' commanded opening
(``data/action[:, 7:9]``), simulated or imported, so these targets exist for any store.

A target spec joins components with ``+``; each gives 3 values (a base-frame point, metres) per
frame t of an episode:

- ``next_event``: the commanded tool point at the next gripper event at or after t (the fingers'
  command crossing from open to closed or back); after an episode's last event, and in an
  episode without events, its last commanded tool point (the end pose). Before a grasp this is
  the grasp point (the object); after it, where the object is taken.
- ``end``: the episode's last commanded tool point.
- ``next_turn``: the commanded tool point at the next corner of the episode's path after t: the
  vertices that remain when the path is simplified to straight segments (Ramer-Douglas-Peucker,
  ``TURN_TOL_M``); past the last corner, the end pose. A task whose gripper never opens or closes
  (plan_path) has no events, and its corners are where the task is: the path turns before and
  after each gap between the walls, so the corners' x is where the gaps are.
- ``ahead<N>`` (e.g. ``ahead16``): the commanded tool point N steps after t, clipped to the
  episode's last frame.
- ``<component>@x`` (also ``@y``, ``@z``; e.g. ``next_event@x``): the point ``AXIS_M`` (5 cm)
  along that axis of the commanded tool orientation (``data/action[:, 3:7]``, wxyz) at the same
  frame as ``<component>``, from its tool point. A tool point says where to grasp; it does not say
  how the gripper turns there, which an elongated object (insert_stick's stick) decides. Paired
  with its component (``next_event+next_event@x``) the head must read the orientation too, and the
  target is still a base-frame point, so it moves to the camera frame as every other one does. In
  SPEC's action the tool frame's x axis is the fingers' opening axis.

The gripper's open/closed threshold is the midpoint of the commanded opening's range over the
whole store (so it is the same for every subset of its episodes, and for a store exported and
re-imported); a store whose commanded opening never changes by 1 mm has no events.
"""

from __future__ import annotations

import re

import numpy as np

from anyview import geometry as geo
from anyview.errors import BadConfigError

_NAMED = ("next_event", "next_turn", "end")  # the components without a parameter
COMPONENTS = (*_NAMED, "ahead<N>", "<component>@x|y|z")
_AHEAD = re.compile(r"ahead([1-9][0-9]*)$")
_AXES = {"x": 0, "y": 1, "z": 2}
AXIS_M = 0.05  # metres along the tool axis: a 10 deg turn moves the point 9 mm, a grasp error's size
TURN_TOL_M = 0.02  # a path that strays less than this from a straight segment has no corner on it
MIN_GRIPPER_RANGE = 1e-3  # metres of commanded opening: below this, the gripper never moved


def parse_spec(spec: str) -> list[str]:
    """The components of a target spec (``next_event+ahead16``), checked."""
    parts = [p.strip() for p in str(spec).split("+")]
    if not parts or any(not p for p in parts):
        raise BadConfigError(f"policy.aux_demo_target {spec!r}: join components with '+', from {', '.join(COMPONENTS)}")
    for p in parts:
        base, at, axis = p.partition("@")
        if (at and axis not in _AXES) or (base not in _NAMED and not _AHEAD.match(base)):
            raise BadConfigError(f"policy.aux_demo_target: unknown component {p!r}; choose from {', '.join(COMPONENTS)}")
    if len(set(parts)) != len(parts):
        raise BadConfigError(f"policy.aux_demo_target {spec!r} names a component twice")
    return parts


def target_dim(spec: str) -> int:
    """Values per frame: 3 per component."""
    return 3 * len(parse_spec(spec))


def gripper_closed(action: np.ndarray) -> np.ndarray | None:
    """Per frame, whether the fingers are commanded closed; None when the store's commanded
    opening never changes (no events can be read)."""
    width = np.abs(np.asarray(action[:, 7], np.float64) - np.asarray(action[:, 8], np.float64))
    if len(width) == 0 or not np.isfinite(width).all() or width.max() - width.min() < MIN_GRIPPER_RANGE:
        return None
    return width < 0.5 * (width.max() + width.min())


def gripper_events(closed: np.ndarray | None, start: int, end: int) -> np.ndarray:
    """Store frame indices in [start, end) where the commanded gripper state changes."""
    if closed is None or end - start < 2:
        return np.zeros(0, np.int64)
    c = closed[start:end]
    return start + 1 + np.nonzero(c[1:] != c[:-1])[0]


def path_corners(points: np.ndarray, tol: float = TURN_TOL_M) -> np.ndarray:
    """Indices of a path's corners [K] (rows of ``points`` [T, 3]), first and last point excluded:
    the points that Ramer-Douglas-Peucker keeps at tolerance ``tol`` (metres)."""
    keep = np.zeros(len(points), bool)
    stack = [(0, len(points) - 1)] if len(points) > 2 else []
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = points[b] - points[a]
        rel = points[a + 1 : b] - points[a]
        n = float(np.linalg.norm(seg))
        # distance to the segment's line; a closed segment (it returns to its start): to the start
        d = np.linalg.norm(np.cross(rel, seg), axis=1) / n if n > 1e-9 else np.linalg.norm(rel, axis=1)
        i = int(np.argmax(d))
        if d[i] > tol:
            keep[a + 1 + i] = True
            stack += [(a, a + 1 + i), (a + 1 + i, b)]
    return np.nonzero(keep)[0]


def demo_targets(action: np.ndarray, episode_ends: np.ndarray, spec: str) -> np.ndarray:
    """Every frame's target [N, 3 x components] (base frame, metres) of a whole store's actions
    [N, 9] with its episode ends."""
    parts = parse_spec(spec)
    action = np.asarray(action)
    pos = np.asarray(action[:, :3], np.float64)
    rot = geo.quat_to_mat(action[:, 3:7]) if any("@" in p for p in parts) and len(action) else None
    ends = np.asarray(episode_ends, np.int64)
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    closed = gripper_closed(action)
    out = np.zeros((len(pos), 3 * len(parts)), np.float64)
    for s, e in zip(starts, ends):
        if e <= s:
            continue
        t = np.arange(s, e)
        for j, spec_part in enumerate(parts):
            part, _, axis = spec_part.partition("@")
            if part == "end":
                src = np.full(len(t), e - 1)
            elif part == "next_event":
                events = gripper_events(closed, s, e)
                # The first event at or after t; past the last one (or with none), the end pose.
                src = np.append(events, e - 1)[np.searchsorted(events, t)]
            elif part == "next_turn":
                corners = s + path_corners(pos[s:e])
                # The first corner after t (at one, the next one is the target); then the end pose.
                src = np.append(corners, e - 1)[np.searchsorted(corners, t, side="right")]
            else:
                src = np.minimum(t + int(_AHEAD.match(part).group(1)), e - 1)
            point = pos[src] if not axis else pos[src] + AXIS_M * rot[src, :, _AXES[axis]]
            out[s:e, 3 * j : 3 * j + 3] = point
    return out
