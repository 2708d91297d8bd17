"""Camera and weather settings, validated."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from ia_bench.config import check_field, preset, spec_from_dict

SUPPORTED_RESOLUTIONS = (64, 96, 128, 288)  # the encoder's input sizes (288: the paper's)
WEATHERS = ("clear", "overcast", "wet_road", "rain", "fog", "dusk", "night", "low_sun")
WEATHER_SETS = {
    # As the CARLA benchmark, disjoint sets for training and testing; low sun (the paper's
    # failure case: glare read as obstacles) and night are test-only. The paper's Town05
    # benchmark, the default, trains under all of them (conf/camera/default.yaml).
    "train": ("clear", "overcast", "wet_road", "rain"),
    "test": ("fog", "dusk", "night", "low_sun"),
    "all": WEATHERS,
}


@dataclass(frozen=True)
class CameraSpec:
    """An ego-centric, heading-up view of the ground; the ego sits ``ego_row`` of the image
    height above the bottom edge, so that most of the view lies ahead."""

    resolution: int = 96  # pixels, square
    # 64 m across, the ego 12% above the bottom: 56 m ahead, so that a US light on the far
    # side of the next intersection is in view from ~20 m before the stop line.
    view_m: float = 64.0  # metres of ground across the image
    ego_row: float = 0.12
    frame_offsets: tuple = (-3, -2, -1, 0)  # the stack's frames, in policy steps (release: -10, -2, -1, 0)
    # a set name of WEATHER_SETS or a list of presets, drawn per episode (conf/camera/default.yaml: why all)
    weathers: str | tuple = "all"
    lateral_augment_m: float = 0.0  # viewpoint augmentation: camera moved up to +-this sideways
    yaw_augment_deg: float = 0.0  # ...and turned up to +-this
    labels: bool = False  # put the label stack in info (costs a little; RL does not need it)
    noise: float = 6.0  # sensor noise, standard deviation in grey levels
    # Samples per pixel side for the ground and the objects, the RGB averaged over them (an
    # anti-aliased image, as a real sensor integrates over its pixel). At 1 a straight road's
    # markings move in whole pixels (0.67 m at 96 px for 64 m), so a lateral offset under half
    # a pixel leaves the image unchanged; at s, the edge pixels' shades resolve 1/s of a pixel.
    supersample: int = 1

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "camera") -> CameraSpec:
        data = dict(data)
        if "frame_offsets" in data:
            data["frame_offsets"] = tuple(int(o) for o in data["frame_offsets"])
        if isinstance(data.get("weathers"), list):
            data["weathers"] = tuple(data["weathers"])
        return spec_from_dict(cls, data, where)

    @property
    def weather_choices(self) -> tuple[str, ...]:
        return WEATHER_SETS[self.weathers] if isinstance(self.weathers, str) else tuple(self.weathers)

    def draw_viewpoint(self, rng) -> tuple[float, float]:
        """Viewpoint augmentation: (lateral m, yaw rad) drawn uniformly within the ranges."""
        return float(rng.uniform(-1, 1) * self.lateral_augment_m), float(
            np.deg2rad(rng.uniform(-1, 1) * self.yaw_augment_deg)
        )

    @property
    def history(self) -> int:
        """How many past frames the stack keeps."""
        return -min(self.frame_offsets)

    def validate(self, where: str = "camera") -> None:
        check_field(
            self.resolution in SUPPORTED_RESOLUTIONS,
            where,
            "resolution",
            f"{self.resolution} is not supported; use one of {SUPPORTED_RESOLUTIONS}",
        )
        check_field(5.0 <= self.view_m <= 200.0, where, "view_m", "must be in [5, 200] m")
        check_field(0.0 <= self.ego_row < 1.0, where, "ego_row", "must be in [0, 1)")
        offsets = self.frame_offsets
        check_field(
            len(offsets) >= 1 and offsets[-1] == 0 and all(a < b for a, b in itertools.pairwise(offsets)),
            where,
            "frame_offsets",
            f"must be increasing and end with 0 (the current frame), got {list(offsets)}",
        )
        check_field(offsets[0] >= -50, where, "frame_offsets", f"reaches {offsets[0]} steps back; at most -50 (5 s)")
        if isinstance(self.weathers, str):
            check_field(
                self.weathers in WEATHER_SETS,
                where,
                "weathers",
                f"unknown set {self.weathers!r}; sets: {sorted(WEATHER_SETS)}",
            )
        else:
            bad = [w for w in self.weathers if w not in WEATHERS]
            check_field(
                not bad and len(self.weathers) > 0,
                where,
                "weathers",
                f"unknown preset(s) {bad}; presets: {list(WEATHERS)}",
            )
        check_field(0.0 <= self.lateral_augment_m <= 3.0, where, "lateral_augment_m", "must be in [0, 3] m")
        check_field(0.0 <= self.yaw_augment_deg <= 30.0, where, "yaw_augment_deg", "must be in [0, 30] degrees")
        check_field(0.0 <= self.noise <= 50.0, where, "noise", "must be in [0, 50]")
        check_field(
            isinstance(self.supersample, int) and 1 <= self.supersample <= 8,
            where,
            "supersample",
            f"must be an integer in [1, 8] (samples per pixel side), got {self.supersample!r}",
        )


def camera_spec(camera: str | dict | CameraSpec | None) -> CameraSpec:
    """A CameraSpec from a preset name (``conf/camera/``), a dict, or a CameraSpec."""
    if isinstance(camera, CameraSpec):
        camera.validate()
        return camera
    if isinstance(camera, str):
        return CameraSpec.from_dict(preset("camera", camera))
    return CameraSpec.from_dict(camera or {})


def viewpoint_affordances(
    lateral_distance: float, rotation: float, viewpoint: tuple[float, float]
) -> tuple[float, float]:
    """The lateral distance and rotation as seen from a camera moved by ``viewpoint``
    (lateral m to the left, yaw rad): the labels that agree with the augmented image."""
    return lateral_distance + viewpoint[0], rotation + viewpoint[1]
