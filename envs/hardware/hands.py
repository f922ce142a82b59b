"""Hand descriptions: which kinematic model, root body, fingertips and joint order a hand has.

A description is a small YAML file (``envs/hardware/hands/<name>.yaml``, or any path):

    name: four_finger
    mjcf: four_finger.xml      # MJCF path relative to the YAML, or builtin:shadow_scene
    root: palm                 # the body whose world pose the driver reports (base pose)
    fingertips: [...]          # sensor bodies, in the order of the tactile arrays
    joints: [...]              # joint names in the order of the driver's joint arrays

Client and server both hold one; the server announces its ``name`` and a digest of the
kinematically relevant content in its ``welcome``, and the client refuses a hand it was not
configured for.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import yaml

from torchrl_energy.kinematics import HandKinematics

__all__ = ["HandDescription", "available_hands", "load_hand"]

HANDS_DIR = Path(__file__).resolve().parent / "hands"


@dataclasses.dataclass(frozen=True)
class HandDescription:
    name: str
    mjcf: str  # resolved: an absolute path or "builtin:..."
    root: str
    fingertips: tuple[str, ...]
    joints: tuple[str, ...]

    @property
    def num_fingers(self) -> int:
        return len(self.fingertips)

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    def mjcf_text(self) -> str:
        if self.mjcf == "builtin:shadow_scene":
            from envs.shadow_hand.scene import SceneConfig, build_scene_xml

            return build_scene_xml(SceneConfig())
        return Path(self.mjcf).read_text()

    def kinematics(self, **kwargs) -> HandKinematics:
        return HandKinematics(self.mjcf_text(), self.root, self.fingertips, self.joints, **kwargs)

    def digest(self) -> str:
        """Short hash of name, root, fingertips and joint order (what both sides must share)."""
        key = json.dumps([self.name, self.root, self.fingertips, self.joints])
        return hashlib.sha256(key.encode()).hexdigest()[:16]

    def summary(self) -> dict:
        return {
            "name": self.name,
            "digest": self.digest(),
            "root": self.root,
            "fingertips": list(self.fingertips),
            "joints": list(self.joints),
        }


def available_hands() -> list[str]:
    return sorted(p.stem for p in HANDS_DIR.glob("*.yaml"))


def load_hand(name_or_path: str) -> HandDescription:
    """A description by name (``shadow``, ``four_finger``) or path to its YAML file."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = HANDS_DIR / f"{name_or_path}.yaml"
    if not path.exists():
        raise ValueError(
            f"hand description {name_or_path!r} not found: use one of {available_hands()} or "
            "the path to a description .yaml"
        )
    raw = yaml.safe_load(path.read_text())
    fields = {f.name for f in dataclasses.fields(HandDescription)}
    if not isinstance(raw, dict) or set(raw) != fields:
        got = sorted(raw) if isinstance(raw, dict) else type(raw).__name__
        raise ValueError(f"hand description {path}: needs exactly the fields {sorted(fields)}, "
                         f"got {got}")  # fmt: skip
    mjcf = str(raw["mjcf"])
    if not mjcf.startswith("builtin:"):
        mjcf = str((path.parent / mjcf).resolve())
        if not Path(mjcf).exists():
            raise ValueError(f"hand description {path}: field 'mjcf': no file {mjcf}")
    elif mjcf != "builtin:shadow_scene":
        raise ValueError(f"hand description {path}: field 'mjcf': unknown builtin {mjcf!r}")
    for key in ("fingertips", "joints"):
        if not isinstance(raw[key], list) or not all(isinstance(x, str) for x in raw[key]):
            raise ValueError(f"hand description {path}: field {key!r} must be a list of names")
        if len(set(raw[key])) != len(raw[key]):
            raise ValueError(f"hand description {path}: field {key!r} repeats a name")
    return HandDescription(
        name=str(raw["name"]),
        mjcf=mjcf,
        root=str(raw["root"]),
        fingertips=tuple(raw["fingertips"]),
        joints=tuple(raw["joints"]),
    )
