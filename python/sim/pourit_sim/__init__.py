"""pourit_sim: closed-loop pouring simulator with the real pourit-daemon in the loop (docs/sim.md)."""

__version__ = "0.1.0"
