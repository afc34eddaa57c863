"""One camera frame as the model reads it: the resize shared by the training dataset and
the policy at inference, so both see the same pixels for the same frame."""

from __future__ import annotations

import cv2
import numpy as np


def decode_frame(frame: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(h, w, 3) uint8 frame -> (3, H, W) uint8, resized with cv2 INTER_AREA when needed."""
    height, width = image_size
    if frame.shape[:2] != (height, width):
        # INTER_AREA averages the source pixels a target pixel covers: no aliasing when
        # shrinking 480x640 camera frames.
        frame = cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(frame.transpose(2, 0, 1))
