"""Drawing helpers shared by the grid worlds: a colour grid to an RGB image with the agent on top."""

from __future__ import annotations

import numpy as np

CELL_PX = 16
AGENT_COLOUR = np.array([255, 140, 0], dtype=np.uint8)


def _arrow_masks(px: int) -> np.ndarray:
    """Boolean triangles pointing up, right, down, left (the four headings), one per cell."""
    ys, xs = np.mgrid[0:px, 0:px] + 0.5
    u = ys / px  # 0 at the top of the cell
    v = np.abs(xs / px - 0.5)  # distance from the vertical centre line
    up = (u > 0.15) & (u < 0.85) & (v < (u - 0.15) * 0.5)
    return np.stack([up, up.T[:, ::-1], up[::-1, :], up.T])


_ARROWS = _arrow_masks(CELL_PX)


def draw_grid(colours: np.ndarray, agent_row: int, agent_col: int, heading: int) -> np.ndarray:
    """Scale an (H, W, 3) uint8 colour grid up to pixels and draw the agent as an arrow.

    :param colours: one colour per cell.
    :param heading: 0 up, 1 right, 2 down, 3 left (row 0 at the top).
    :return: an (H * CELL_PX, W * CELL_PX, 3) uint8 image.
    """
    image = np.repeat(np.repeat(colours, CELL_PX, axis=0), CELL_PX, axis=1)
    # thin grid lines so single cells stay readable in videos
    image[::CELL_PX, :] //= 2
    image[:, ::CELL_PX] //= 2
    cell = image[
        agent_row * CELL_PX : (agent_row + 1) * CELL_PX, agent_col * CELL_PX : (agent_col + 1) * CELL_PX
    ]
    cell[_ARROWS[heading]] = AGENT_COLOUR
    return image


ANSI_ARROWS = "^>v<"
