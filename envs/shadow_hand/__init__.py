"""Shadow Hand fingertip grasp in MuJoCo: scene, dm_control task, controller, TorchRL env."""

from envs.shadow_hand.env import ShadowHandGraspEnv, make_env
from envs.shadow_hand.sensors import TactileSensorConfig

__all__ = ["ShadowHandGraspEnv", "TactileSensorConfig", "make_env"]
