"""Drawing the finger with Pillow: links, joints, tendon, object, contact force, phase."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from funnelgrasp.plant import DiskObject, FingerModel, FingerPlant

__all__ = ["render_frame"]

#: [m] the drawn part of the palm frame: x from -0.14 to 0.2, y from -0.06 to 0.28
VIEW = (-0.14, 0.20, -0.06, 0.28)
#: [m/N] length of the contact-force arrow per newton
FORCE_SCALE = 0.1


def _pixel(point: npt.ArrayLike, scale: float) -> tuple[float, float]:
    """A point of the palm frame [m] in image coordinates [px] (``scale`` [px/m])."""
    x_min, _, _, y_max = VIEW
    p = np.asarray(point, dtype=np.float64)
    return (float((p[0] - x_min) * scale), float((y_max - p[1]) * scale))


def _link_direction(angle: float) -> npt.NDArray[np.float64]:
    """Unit vector along a link at absolute angle ``angle`` [rad]."""
    return np.array([np.cos(angle), np.sin(angle)])


def _draw_object(
    draw: ImageDraw.ImageDraw, obj: DiskObject, travel: float, scale: float
) -> None:
    """The disk at ``travel`` [m] along its slide (and the slide, if it moves)."""
    direction = np.asarray(obj.slide_direction)
    center = np.asarray(obj.center) + travel * direction
    if obj.movable:
        draw.line(
            [
                _pixel(np.asarray(obj.center) - 0.06 * direction, scale),
                _pixel(np.asarray(obj.center) + 0.06 * direction, scale),
            ],
            fill=(160, 160, 160),
            width=2,
        )
    r = obj.radius * scale
    cx, cy = _pixel(center, scale)
    fill = (120, 170, 220) if obj.movable else (170, 170, 175)
    draw.ellipse(
        [cx - r, cy - r, cx + r, cy + r], fill=fill, outline=(60, 60, 70), width=2
    )


def _draw_finger(
    draw: ImageDraw.ImageDraw,
    x: npt.NDArray[np.float64],
    joints: npt.NDArray[np.float64],
    width: int,
    scale: float,
) -> None:
    """The two links ``width`` [px] wide, the tendon along them and the joints."""
    for a, b in ((joints[0], joints[1]), (joints[1], joints[2])):
        draw.line([_pixel(a, scale), _pixel(b, scale)], fill=(70, 80, 95), width=width)
    # the tendon runs along the palmar side of both links
    offset = 0.006
    normals = [
        np.array([-np.sin(x[0]), np.cos(x[0])]),
        np.array([-np.sin(x[0] + x[1]), np.cos(x[0] + x[1])]),
    ]
    tendon = [
        joints[0] + offset * normals[0],
        joints[1] + offset * normals[0],
        joints[1] + offset * normals[1],
        joints[2] + offset * normals[1],
    ]
    draw.line([_pixel(p, scale) for p in tendon], fill=(205, 60, 50), width=2)
    for joint in joints[:2]:
        jx, jy = _pixel(joint, scale)
        draw.ellipse(
            [jx - 6, jy - 6, jx + 6, jy + 6],
            fill=(240, 240, 240),
            outline=(40, 40, 40),
            width=2,
        )


def _draw_contact_forces(
    draw: ImageDraw.ImageDraw,
    x: npt.NDArray[np.float64],
    joints: npt.NDArray[np.float64],
    contact_force: npt.NDArray[np.float64],
    contact_distance: npt.NDArray[np.float64],
    scale: float,
) -> None:
    """An arrow per link in contact, :data:`FORCE_SCALE` [m/N] long per newton."""
    for link in (0, 1):
        force = contact_force[link]
        if np.linalg.norm(force) > 1e-4:
            angle = x[0] if link == 0 else x[0] + x[1]
            start = joints[link] + contact_distance[link] * _link_direction(angle)
            end = start + FORCE_SCALE * force
            draw.line(
                [_pixel(start, scale), _pixel(end, scale)], fill=(30, 140, 60), width=3
            )
            ex, ey = _pixel(end, scale)
            draw.ellipse([ex - 4, ey - 4, ex + 4, ey + 4], fill=(30, 140, 60))


def render_frame(
    plant: FingerPlant,
    x: npt.NDArray[np.float64],
    contact_force: npt.NDArray[np.float64],
    contact_distance: npt.NDArray[np.float64],
    text: str,
    size: int = 400,
) -> npt.NDArray[np.uint8]:
    """One RGB frame ``(size, size, 3)`` of the finger in state ``x``.

    Args:
        plant: The finger and its object.
        x: State ``(6,)``.
        contact_force: World force on each link ``(2, 2)`` [N].
        contact_distance: Contact point's distance along each link ``(2,)`` [m].
        text: Caption (phase, time, force).
        size: Width and height [px].
    """
    x_min, x_max, y_min, _ = VIEW
    scale = size / (x_max - x_min)
    image = Image.new("RGB", (size, size), (250, 250, 247))
    draw = ImageDraw.Draw(image)
    palm = [_pixel((x_min, 0.0), scale), _pixel((x_max, y_min), scale)]
    draw.rectangle(palm, fill=(222, 214, 200))
    joints = FingerModel(plant.params).joint_positions(x[:2])
    obj = plant.obj
    if obj is not None:
        _draw_object(draw, obj, x[4], scale)
    pad = max(2, int(2 * obj.pad_radius * scale)) if obj is not None else 8
    _draw_finger(draw, x, joints, pad, scale)
    _draw_contact_forces(draw, x, joints, contact_force, contact_distance, scale)
    draw.text((8, 8), text, fill=(20, 20, 20))
    return np.asarray(image, dtype=np.uint8)
