"""A hand behind the torchrl-energy hand protocol (ZeroMQ + msgpack; ``PROTOCOL.md``): the TorchRL
env, its client, the servers (sim, replay) with their safety layer, recordings and hand
descriptions."""

from envs.hardware.client import HardwareClient, HardwareConnectionError, HardwareError
from envs.hardware.env import HardwareHandEnv, make_env
from envs.hardware.hands import HandDescription, load_hand

__all__ = [
    "HandDescription",
    "HardwareClient",
    "HardwareConnectionError",
    "HardwareError",
    "HardwareHandEnv",
    "load_hand",
    "make_env",
]
