"""The in-process flight: the nodes' components wired through an in-memory network."""

from deploy.inprocess.link import MemoryLink
from deploy.inprocess.loop import DESIGNS, Flight, build_nodes, fly

__all__ = ["DESIGNS", "Flight", "MemoryLink", "build_nodes", "fly"]
