"""The four braking policies of the blind-corner study, decoded once into typed flags.

onboard: the rover's own sensors; onboard_cautious: + occlusion-aware caution; connected: + the
pole camera over V2I; connected_cautious: + caution whenever the V2I data is stale."""

from __future__ import annotations

import dataclasses as dc
import enum

from lbdrake.errors import ScenarioError


class Caution(enum.Enum):
    """When the controller limits its speed for phantom agents behind occlusions."""
    OFF = "off"
    ALWAYS = "always"                    # onboard_cautious
    WHEN_V2I_STALE = "when_v2i_stale"    # connected_cautious: only while the V2I data is old


@dc.dataclass(frozen=True)
class Policy:
    name: str
    connected: bool          # the pole camera's tracks reach the rover over V2I
    caution: Caution

    @staticmethod
    def of(name: str) -> "Policy":
        try:
            return POLICIES[name]
        except KeyError:
            raise ScenarioError(f"field 'policy': unknown policy '{name}' (one of {', '.join(POLICIES)})") from None


POLICIES = {p.name: p for p in (
    Policy("onboard", connected=False, caution=Caution.OFF),
    Policy("onboard_cautious", connected=False, caution=Caution.ALWAYS),
    Policy("connected", connected=True, caution=Caution.OFF),
    Policy("connected_cautious", connected=True, caution=Caution.WHEN_V2I_STALE),
)}
