"""The ``sight`` params section: the camera, the boxes and the render of the visibility stage."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from kg.params import setting

if TYPE_CHECKING:
    from nav_eval.sight.camera import CameraSpec
    from nav_eval.sight.table import SightParams

BOXES = ("aabb", "obb")


@dataclass(frozen=True)
class SightConfig:
    image_size: int = setting(300, "pixels (reference code)", min=1, max=4096)
    fov_deg: float = setting(120, "horizontal = vertical field of view", min=1.0, max=179.0)
    horizon_deg: float = setting(0, "", min=-89.0, max=89.0)
    eye_above_floor_top: float = setting(1.576, "metres above the top of the Floor box", min=0.0, min_open=True,
                                         max=5.0)
    views: int = setting(4, "360 degree scan, yaw 0/90/180/270", min=1, max=360)
    boxes: str = setting("aabb", "aabb | obb (oriented boxes where the dump has them)", choices=BOXES)
    render_size: int = setting(
        300, "Render resolution of the fast method (validated against the exact cast;\n"
        "300 = the image itself: the fast caster is then exact up to float ties).", min=1, max=4096)
    summary_threshold: float = setting(
        0.01, "metrics.json only: \"visible\" counts use this area fraction (the policy's own\n"
        "threshold, nav.visible_area_threshold, is applied at lookup, no re-render).", min=0.0, max=1.0)
    scenes: tuple[str, ...] | None = setting(None, "Restrict to these scenes (a list of names; null = every scene).",
                                             min_len=1, unique=True, nullable=True)

    def camera(self) -> CameraSpec:
        from nav_eval.sight.camera import CameraSpec

        return CameraSpec(image_size=int(self.image_size), fov_deg=float(self.fov_deg),
                          horizon_deg=float(self.horizon_deg), eye_above_floor_top=float(self.eye_above_floor_top),
                          views=int(self.views))

    def params(self) -> SightParams:
        from nav_eval.sight.table import SightParams

        return SightParams(camera=self.camera(), render_size=int(self.render_size), use_obb=self.boxes == "obb")
