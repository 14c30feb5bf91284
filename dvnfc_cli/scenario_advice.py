"""Advice on a valid scenario that will not do what its author most likely meant.

Validation (`scenario.py`) refuses what cannot run; this names what runs but is probably a
slip, one warning per finding, naming the field to look at. Nothing here stops a run.
"""

from __future__ import annotations

from dataclasses import dataclass

from dvnfc_cli.config import Scenario, Variant


@dataclass(frozen=True)
class Advice:
    field: str
    """The scenario key to look at (dotted path, as in errors and --set)."""
    message: str

    def line(self, source: str) -> str:
        """One line for the user: `SOURCE: FIELD: MESSAGE`."""
        return f"{source}: {self.field}: {self.message}"


def advise(sc: Scenario) -> tuple[Advice, ...]:
    """What in `sc` is valid but likely a slip (empty for the corpus's scenarios)."""
    out: list[Advice] = []
    standoff_m, max_depth_m = sc.controller.standoff_m, sc.camera.max_depth_m
    if standoff_m >= max_depth_m:
        out.append(
            Advice(
                "controller.standoff_m",
                f"{standoff_m:g} m is not inside camera.max_depth_m ({max_depth_m:g} m): from the "
                "formation the worker reads no depth, so his detections cannot be placed",
            )
        )
    c, defaults = sc.controller, type(sc.controller)()
    if c.variant == Variant.DVNFC and c.lambda3 != defaults.lambda3:
        out.append(
            Advice(
                "controller.lambda3",
                f"{c.lambda3:g} changes nothing in the dvnfc variant (it weights the paper variant's "
                "observation term; dvnfc's is weighted by controller.observation_weight)",
            )
        )
    if c.lambda2 != defaults.lambda2:
        out.append(
            Advice(
                "controller.lambda2",
                f"{c.lambda2:g} changes no position: det(R_h), the UAV's own covariance, does not depend "
                "on where it goes, so its term is a constant of the cost",
            )
        )
    return tuple(out)
