"""The project's shared vocabularies, defined once and imported everywhere.

Semantic classes, navigation commands and intersection manoeuvres are used by the world,
the camera, the encoder's losses and the RL networks: each is an ``IntEnum`` so that its
integer value is the label stored in datasets and the index of a network branch.
"""

from __future__ import annotations

from enum import IntEnum


class SemanticClass(IntEnum):
    """The paper's 6 segmentation classes (label values of the camera's label image)."""

    MOVING_OBSTACLE = 0  # vehicles and pedestrians
    TRAFFIC_LIGHT = 1
    ROAD_MARKING = 2
    ROAD = 3
    SIDEWALK = 4
    BACKGROUND = 5


class Command(IntEnum):
    """The paper's 6 navigation commands; one conditional branch of the RL network each."""

    FOLLOW_LANE = 0
    LEFT = 1
    RIGHT = 2
    STRAIGHT = 3
    CHANGE_LANE_LEFT = 4
    CHANGE_LANE_RIGHT = 5


class Manoeuvre(IntEnum):
    """What a route does at an intersection; each maps to the command issued before it."""

    LEFT = 1
    RIGHT = 2
    STRAIGHT = 3

    @property
    def command(self) -> Command:
        return Command(int(self))

    @classmethod
    def parse(cls, name: str | int | Manoeuvre) -> Manoeuvre:
        """Accept 'left' / 'LEFT' / Manoeuvre.LEFT; raise ValueError naming the choices."""
        if isinstance(name, cls):
            return name
        try:
            return cls[str(name).upper()]
        except KeyError:
            choices = ", ".join(m.name.lower() for m in cls)
            raise ValueError(f"unknown manoeuvre {name!r}: choose one of {choices}") from None


class LightState(IntEnum):
    """State of one approach's signal. The binary affordance is ``state == GREEN``."""

    RED = 0
    YELLOW = 1
    GREEN = 2


# What the RL network reads its state with (ia_bench.rl.inputs): "frozen", the frozen encoder's
# features (implicit affordances); "predicted", its FC heads' affordances (explicit affordances
# as CAL reads them, a control); "explicit", the ground-truth affordances (an oracle control);
# the pixel torsos, pixels and a torso trained by RL alone (Figure 7).
ENCODER_TORSOS = ("frozen", "predicted")  # the torsos that read a pretrained encoder
PIXEL_TORSOS = ("dqn84", "dqn", "resnet18")
RL_TORSOS = (*ENCODER_TORSOS, "explicit", *PIXEL_TORSOS)
CAMERA_TORSOS = (*ENCODER_TORSOS, *PIXEL_TORSOS)  # whose states the camera's frames make: all but the oracle's
