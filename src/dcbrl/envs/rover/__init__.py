"""The continuous-state rover world (issue 16): scenarios, the batched compiled core, tile coding
and the PettingZoo façade ``dcbrl/Rover-v0`` (docs/rover.md)."""
