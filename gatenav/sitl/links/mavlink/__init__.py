"""The SITL as a PX4-like MAVLink 2 vehicle: :mod:`.endpoint` (UDP, parsing under a budget, peers, the
vehicle's own modes and link-loss failsafes), :mod:`.commands` (commands, modes, parameters, missions,
position targets), :mod:`.telemetry` (streams and replies), :mod:`.modes` (PX4's custom-mode encoding),
:mod:`.params` (the parameter protocol under PX4's names over the shared firmware table)."""

from .endpoint import GATE_TUNNEL_PAYLOAD_TYPE, MavlinkEndpoint, signing_timestamp

__all__ = ["GATE_TUNNEL_PAYLOAD_TYPE", "MavlinkEndpoint", "signing_timestamp"]
