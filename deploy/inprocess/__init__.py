"""The in-process flight: the nodes' components wired through an in-memory network."""

from cloudwing.deploy.inprocess.link import MemoryLink
from cloudwing.deploy.inprocess.loop import DESIGNS, Flight, build_nodes, fly

__all__ = ["DESIGNS", "Flight", "MemoryLink", "build_nodes", "fly"]
