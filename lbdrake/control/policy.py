"""The four braking policies of the blind-corner study, decoded once into typed flags.

onboard: the rover's own sensors; onboard_cautious: + occlusion-aware caution; connected: + the
pole camera over V2I, and caution once the link is lost (silent for longer than the controller's
v2i_lost_s: it must not drive on trusting a camera it no longer hears); connected_cautious: +
caution whenever the V2I data is stale."""

from __future__ import annotations

import dataclasses as dc
import enum

from lbdrake.errors import ScenarioError


class Caution(enum.Enum):
    """When the controller limits its speed for phantom agents behind occlusions."""

    OFF = "off"
    ALWAYS = "always"  # onboard_cautious
    WHEN_V2I_STALE = "when_v2i_stale"  # connected_cautious: only while the V2I data is old
    WHEN_V2I_LOST = "when_v2i_lost"  # connected: only once the link has gone silent

    @property
    def uses_v2i(self) -> bool:
        """Caution that stands down while the pole camera's data is fresh enough."""
        return self in (Caution.WHEN_V2I_STALE, Caution.WHEN_V2I_LOST)


@dc.dataclass(frozen=True)
class Policy:
    name: str
    connected: bool  # the pole camera's tracks reach the rover over V2I
    caution: Caution

    @staticmethod
    def of(name: str) -> Policy:
        try:
            return POLICIES[name]
        except KeyError:
            raise ScenarioError(f"field 'policy': unknown policy '{name}' (one of {', '.join(POLICIES)})") from None


POLICIES = {
    p.name: p
    for p in (
        Policy("onboard", connected=False, caution=Caution.OFF),
        Policy("onboard_cautious", connected=False, caution=Caution.ALWAYS),
        Policy("connected", connected=True, caution=Caution.WHEN_V2I_LOST),
        Policy("connected_cautious", connected=True, caution=Caution.WHEN_V2I_STALE),
    )
}
