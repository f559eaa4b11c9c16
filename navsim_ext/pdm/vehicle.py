"""Ego vehicle geometry: nuPlan's ``VehicleParameters`` and ``get_pacifica_parameters()`` (the NAVSIM ego)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class VehicleParameters:
    """Box and axle geometry of the ego, all lengths in metres measured from the rear axle."""

    width: float
    front_length: float  # rear axle -> front bumper
    rear_length: float  # rear axle -> rear bumper
    length: float
    wheel_base: float
    cog_position_from_rear_axle: float
    height: float

    @property
    def half_length(self) -> float:
        return self.length / 2.0

    @property
    def half_width(self) -> float:
        return self.width / 2.0

    @property
    def rear_axle_to_center(self) -> float:
        """Distance from the rear axle forward to the box centre (nuPlan: half_length - rear_length)."""
        return self.half_length - self.rear_length


# nuPlan ``get_pacifica_parameters()``: width is 2 * 1.1485 there.
PACIFICA = VehicleParameters(
    width=1.1485 * 2.0,
    front_length=4.049,
    rear_length=1.127,
    length=4.049 + 1.127,
    wheel_base=3.089,
    cog_position_from_rear_axle=1.67,
    height=1.777,
)
