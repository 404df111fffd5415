"""Contact sheets: the frames and crops a clip classifier saw, as small JPEGs for the report.

An operator who reads "the video classifier says: open" should be able to
see what it looked at: which frames the sampler picked (with the ROI box
drawn on them) and the crops the network actually received.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from taskmon.errors import TaskmonError


def contact_sheet(images: Sequence[np.ndarray], columns: int = 8, tile: int = 96,
                  labels: Sequence[str] | None = None) -> np.ndarray:
    """Tile RGB images (any size) into one RGB sheet, each scaled to ``tile`` pixels wide."""
    if not images:
        raise ValueError("contact_sheet needs at least one image")
    tiles = []
    for k, image in enumerate(images):
        h, w = image.shape[:2]
        height = max(1, int(round(tile * h / max(w, 1))))
        t = cv2.resize(np.ascontiguousarray(image[..., :3]), (tile, height), interpolation=cv2.INTER_AREA)
        if labels is not None and k < len(labels):
            cv2.putText(t, str(labels[k]), (2, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 0), 1, cv2.LINE_AA)
        tiles.append(t)
    height = max(t.shape[0] for t in tiles)
    columns = max(1, min(columns, len(tiles)))
    rows = (len(tiles) + columns - 1) // columns
    sheet = np.zeros((rows * height, columns * tile, 3), dtype=np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * height:r * height + t.shape[0], c * tile:(c + 1) * tile] = t
    return sheet


def frames_with_boxes(frames: Sequence[np.ndarray], boxes: Sequence[Sequence[int]]) -> list[np.ndarray]:
    """Copies of the frames with their crop box drawn in yellow."""
    out = []
    for frame, box in zip(frames, boxes):
        image = np.ascontiguousarray(frame[..., :3]).copy()
        x0, y0, x1, y1 = (int(v) for v in box)
        cv2.rectangle(image, (x0, y0), (max(x0, x1 - 1), max(y0, y1 - 1)), (255, 220, 0), 1)
        out.append(image)
    return out


def write_jpeg(path: Path, image: np.ndarray, quality: int = 80) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    ok = cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise TaskmonError(f"{path}: cannot write the classifier's contact sheet")
    return path
