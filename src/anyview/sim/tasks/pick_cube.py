"""Pick Cube (paper A.1 a): pick up a cube of a random colour from a random place."""

from __future__ import annotations

import numpy as np

from anyview.sim.camera import Box, ViewSpace
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.common import PALETTE, TABLE_CENTER_X, front_view, paper_view, set_rgba, y_ablation_spaces
from anyview.sim.tasks.lift_cube import CubeTask

COLOURS = list(PALETTE)


@register
class PickCube(CubeTask):
    name = "pick_cube"
    description = "pick up a cube of random colour from a random place on the table"
    max_steps = 70
    place_x = (-0.15, 0.15)
    place_y = (-0.2, 0.2)
    lift = 0.08

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        super().reset(scene, rng)
        self.colour = COLOURS[int(rng.integers(len(COLOURS)))]
        set_rgba(scene, self.cube.root_body, PALETTE[self.colour])

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.52, 0.0, 0.0)
        paper = paper_view((Box(lo=(1.8, -1.0, 2.0), hi=(2.5, 1.0, 3.0)),), target, (20.0, 24.0))
        # Framed so the cube covers ~4.5 px at 64 px (2.5 px with fovy 45-50 aimed at 0.52, 0, 0,
        # where no policy learned to see it) while the gripper and cube stay in the image over
        # every step of 30 of 30 expert episodes (benchmarks/framing.py).
        return {
            "default": front_view((TABLE_CENTER_X - 0.01, 0.0, -0.06), fovy=(24.0, 30.0)),
            "paper": paper,
            **y_ablation_spaces(paper),
        }
