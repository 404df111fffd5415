"""Pieces of scenery shared by the scenarios: a room, a bookshelf with books, a table, a person.

Positions are in the robot base frame (x forward, y left, z up, floor at 0).
Every builder takes the trial's random generator so sizes, colours and
placements vary between trials (nominal variability) yet repeat exactly
for the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from taskmon.simulator import textures
from taskmon.simulator.render import Placed, TexturedPlane
from taskmon.simulator.shapes import (
    FURNITURE,
    NEAR_OBJECTS,
    Solid,
    box,
    cylinder,
    pose,
    segment_frame,
    two_link_elbow,
)

X, Y, Z = np.eye(3)

BOOK_COLORS = np.array([[170, 40, 40], [40, 70, 150], [35, 120, 60], [200, 160, 40], [110, 50, 120],
                        [30, 30, 35], [210, 210, 200], [180, 90, 30], [60, 140, 160], [140, 30, 70]], float)
PAGES = (235, 228, 205)


def room(rng: np.random.Generator, wall_x: float, floor: str = "wood", half_width: float = 2.5,
         height: float = 2.6, floor_from: float = 0.3, side_walls: bool = True) -> list[TexturedPlane]:
    """Floor, back wall (and side walls) as textured planes, floor first."""
    floor_tex = textures.pick(rng, "wood_floor" if floor == "wood" else "tiled_floor")
    depth = wall_x - floor_from
    # texture rows run from the wall towards the robot, columns from left (+y) to right
    planes = [TexturedPlane(np.array([wall_x, half_width, 0.0]), -Y, -X, 2 * half_width, depth, floor_tex)]
    wall_tex = textures.pick(rng, "wallpaper")
    planes.append(TexturedPlane(np.array([wall_x, half_width, height]), -Y, -Z, 2 * half_width, height, wall_tex))
    if side_walls:
        for side in (1, -1):
            tex = textures.pick(rng, "wallpaper", 330, 300)
            planes.append(TexturedPlane(np.array([floor_from, side * half_width, height]), X, -Z, depth, height, tex))
    return planes


@dataclass
class Shelf:
    """A bookshelf: front face at ``front_x``, centred at y = 0, boards at ``board_z`` (tops)."""

    front_x: float
    depth: float
    width: float
    board_z: list[float]
    board: float = 0.02

    def solids(self, rng: np.random.Generator) -> list[Placed]:
        wood = np.array([150, 105, 65]) * rng.uniform(0.8, 1.15)
        cx = self.front_x + self.depth / 2
        top = self.board_z[-1] + self.board
        out = []
        for z in self.board_z:
            out.append(Placed(box((self.depth, self.width, self.board), wood, "", FURNITURE),
                              pose(cx, 0, z - self.board / 2)))
        for side in (-1, 1):
            out.append(Placed(box((self.depth, self.board, top), wood * 0.9, "", FURNITURE),
                              pose(cx, side * (self.width / 2 + self.board / 2), top / 2)))
        return out

    def back_panel_solid(self, rng: np.random.Generator) -> Placed:
        """The back panel as a flat box: mostly hidden by books, so drawing it as a face is enough."""
        top = self.board_z[-1]
        wood = np.array([165, 120, 78]) * rng.uniform(0.75, 1.1)
        return Placed(box((0.01, self.width, top), wood, "", FURNITURE),
                      pose(self.front_x + self.depth - 0.005, 0.0, top / 2))

    def back_panel(self, rng: np.random.Generator) -> TexturedPlane:
        top = self.board_z[-1]
        return TexturedPlane(np.array([self.front_x + self.depth, self.width / 2, top]), -Y, -Z, self.width, top,
                             textures.pick(rng, "wood_panel"))


@dataclass
class Book:
    thickness: float  # along y
    depth: float  # along x
    height: float  # along z
    color: np.ndarray

    def solid(self, name: str = "", layer: int = NEAR_OBJECTS) -> Solid:
        c = self.color
        # spine (-x) in the cover colour, a lighter band; page edges on top and at the back
        return box((self.depth, self.thickness, self.height), c * 0.85, name, layer,
                   face_colors={0: tuple(c), 1: PAGES, 5: PAGES})


def random_book(rng: np.random.Generator, thick: tuple[float, float] = (0.022, 0.05)) -> Book:
    color = BOOK_COLORS[int(rng.integers(0, len(BOOK_COLORS)))] * rng.uniform(0.8, 1.15)
    return Book(float(rng.uniform(*thick)), float(rng.uniform(0.15, 0.21)), float(rng.uniform(0.18, 0.27)),
                np.clip(color, 0, 255))


def fill_board(rng: np.random.Generator, shelf: Shelf, board_top: float, gaps: list[tuple[float, float]],
               fill: float = 0.9) -> list[tuple[Book, np.ndarray]]:
    """Books standing on a board from left to right, leaving the [y0, y1] gaps free; (book, pose) pairs."""
    out = []
    y = shelf.width / 2 - 0.01
    while y > -shelf.width / 2 + 0.03:
        book = random_book(rng)
        y_c = y - book.thickness / 2
        if any(g0 - book.thickness / 2 < y_c < g1 + book.thickness / 2 for g0, g1 in gaps):
            y = min(g0 for g0, g1 in gaps if g0 - book.thickness / 2 < y_c < g1 + book.thickness / 2) - 0.002
            continue
        if y_c - book.thickness / 2 < -shelf.width / 2:
            break
        if rng.random() < fill:
            x_c = shelf.front_x + 0.015 + book.depth / 2 + rng.uniform(0, 0.03)
            out.append((book, pose(x_c, y_c, board_top + book.height / 2, yaw=rng.normal(0, 0.02))))
        y -= book.thickness + rng.uniform(0.0, 0.004)
    return out


def table(rng: np.random.Generator, x0: float, x1: float, y0: float, y1: float, height: float,
          color: tuple[float, float, float] | None = None) -> list[Placed]:
    top_color = np.array(color if color is not None else (200, 195, 185)) * rng.uniform(0.85, 1.1)
    out = [Placed(box((x1 - x0, y1 - y0, 0.04), top_color, "", FURNITURE), pose((x0 + x1) / 2, (y0 + y1) / 2,
                                                                              height - 0.02))]
    for x in (x0 + 0.04, x1 - 0.04):
        for y in (y0 + 0.04, y1 - 0.04):
            out.append(Placed(box((0.05, 0.05, height - 0.04), top_color * 0.6, "", FURNITURE),
                              pose(x, y, (height - 0.04) / 2)))
    return out


SKIN = np.array([224, 172, 140])


@dataclass
class Person:
    """A standing person made of boxes; ``hand`` and the right arm move, the rest walks with ``base``.

    People are rebuilt every frame (limbs change length on screen as they move), so each body part
    is one unit box, made once, and placed with a pose that also scales it to the part's size.
    """

    shirt: np.ndarray
    trousers: np.ndarray
    skin: np.ndarray
    height: float
    _parts: dict = field(default_factory=dict, repr=False)

    @classmethod
    def random(cls, rng: np.random.Generator) -> Person:
        shirt = np.array([rng.uniform(30, 220), rng.uniform(30, 200), rng.uniform(30, 220)])
        return cls(shirt, np.array([50, 55, 80]) * rng.uniform(0.6, 1.4), SKIN * rng.uniform(0.6, 1.05),
                   float(rng.uniform(1.62, 1.88)))

    def shoulder(self, x: float, y: float, side: float = -1.0, facing: float = np.pi) -> np.ndarray:
        """Right shoulder (side -1 in the person's frame) position for a person at (x, y) facing ``facing``."""
        h = self.height
        lateral = np.array([-np.sin(facing), np.cos(facing), 0.0])
        return np.array([x, y, 0.0]) + side * 0.2 * lateral + np.array([0, 0, h * 0.82])

    def _part(self, key: str, color: np.ndarray, name: str, layer: int, round_: bool = False) -> Solid:
        cache_key = (key, name, layer)
        if cache_key not in self._parts:
            self._parts[cache_key] = cylinder(0.5, 1.0, tuple(color), name, layer) if round_ else \
                box((1.0, 1.0, 1.0), color, name, layer)
        return self._parts[cache_key]

    def solids(self, x: float, y: float, hand: np.ndarray | None, facing: float = np.pi, phase: float = 0.0,
               layer: int = NEAR_OBJECTS, name: str = "person", hand_name: str = "hand") -> list[Placed]:
        """The person at (x, y) facing ``facing`` (yaw), right hand at ``hand`` (None: arm hanging)."""
        h = self.height
        out: list[Placed] = []
        yaw = facing
        lateral = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        base = np.array([x, y, 0.0])
        hip = h * 0.5

        def put(key: str, color: np.ndarray, T: np.ndarray, size: tuple[float, float, float], part_name: str = name,
                round_: bool = False) -> None:
            out.append(Placed(self._part(key, color, part_name, layer, round_), T @ np.diag([*size, 1.0])))

        swing = 0.25 * np.sin(phase)
        for side, s in ((1, swing), (-1, -swing)):
            foot = base + side * 0.1 * lateral + fwd * s * 0.4
            T, length = segment_frame(base + side * 0.1 * lateral + np.array([0, 0, hip]), foot)
            put("leg", self.trousers, T, (length, 0.13, 0.15))
        put("torso", self.shirt, pose(*(base + np.array([0, 0, hip + h * 0.17])), yaw=yaw), (0.24, 0.42, h * 0.34))
        put("neck", self.skin, pose(*(base + np.array([0, 0, h * 0.86]))), (0.1, 0.1, 0.1), round_=True)
        put("head", self.skin, pose(*(base + np.array([0, 0, h * 0.93])), yaw=yaw), (0.2, 0.17, 0.22))
        put("hair", np.array([60, 40, 30]), pose(*(base + np.array([0, 0, h * 0.995]) - fwd * 0.05), yaw=yaw),
            (0.06, 0.18, 0.06))
        # left arm hangs (swinging while walking)
        ls = base + 0.21 * lateral + np.array([0, 0, h * 0.82])
        lh = ls + np.array([0, 0, -0.55]) + fwd * 0.15 * np.sin(phase + np.pi)
        T, length = segment_frame(ls, lh)
        put("sleeve", self.shirt * 0.9, T, (length, 0.09, 0.09))
        # right arm: to the hand target through an elbow below the shoulder-hand line
        rs = base - 0.21 * lateral + np.array([0, 0, h * 0.82])
        target = rs + np.array([0, 0, -0.55]) + fwd * 0.15 * np.sin(phase) if hand is None else np.asarray(hand)
        elbow = two_link_elbow(rs, target, 0.30, 0.28, np.array([0, 0, -1.0]) - 0.3 * lateral)
        T, length = segment_frame(rs, elbow)
        put("sleeve", self.shirt * 0.9, T, (length, 0.09, 0.09))
        T, length = segment_frame(elbow, target)
        put("forearm", self.skin, T, (length, 0.075, 0.075), hand_name)
        T = T.copy()
        T[:3, 3] = target + T[:3, 0] * 0.045
        put("hand", self.skin * 0.95, T, (0.1, 0.05, 0.09), hand_name)
        return out
