"""Where the Franka Panda model lives, and copies of its URDF that other tools can load.

The model is example-robot-data's Panda, found through the installed distribution (never a
hard-coded path; nothing is downloaded). Its mesh URIs are ``package://example-robot-data/...``:
pinocchio resolves them with ``package_dirs``; PyBullet needs absolute paths, so
:func:`urdf_for_pybullet` writes a rewritten copy; Rerun resolves ``package://`` through
``ROS_PACKAGE_PATH`` (:func:`ros_package_path`).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import tempfile
from pathlib import Path

#: Tool frame used by every stage.
TOOL_FRAME = "panda_hand_tcp"
#: Arm joints in order (the fingers are locked for planning).
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")


class PandaAssetsError(RuntimeError):
    """The example-robot-data distribution (or its Panda files) cannot be found."""


@functools.cache
def share_dir() -> Path:
    """``<site-packages>/cmeel.prefix/share``: the folder that contains ``example-robot-data``."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:  # pragma: no cover - install error
        raise PandaAssetsError(
            "example-robot-data is not installed: run `pip install -e .`"
        ) from exc
    for f in dist.files or ():
        s = str(f)
        if s.endswith("panda_description/urdf/panda.urdf"):
            urdf = Path(str(dist.locate_file(f)))
            return urdf.parents[4]
    raise PandaAssetsError("example-robot-data has no panda_description/urdf/panda.urdf")


def package_dir() -> Path:
    """The ``example-robot-data`` package folder (``package://example-robot-data`` maps here)."""
    return share_dir() / "example-robot-data"


def urdf_path() -> Path:
    """The original Panda URDF (with ``package://`` mesh URIs)."""
    return package_dir() / "robots" / "panda_description" / "urdf" / "panda.urdf"


def ros_package_path() -> str:
    """Value for ``ROS_PACKAGE_PATH`` so Rerun's URDF loader finds the meshes."""
    return str(share_dir())


@functools.cache
def urdf_copy(robot_name: str | None = None, absolute_meshes: bool = True) -> Path:
    """A copy of the Panda URDF, written once to the temp dir (named by content hash).

    Args:
        robot_name: rename the ``<robot>`` (e.g. so two stages' robots do not share Rerun
            entity paths when their recordings are merged); None keeps ``panda``.
        absolute_meshes: rewrite ``package://`` mesh URIs to absolute paths (PyBullet needs
            this; Rerun resolves ``package://`` through :func:`ros_package_path`).
    """
    text = urdf_path().read_text()
    if absolute_meshes:
        text = text.replace("package://example-robot-data/", str(package_dir()) + "/")
    if robot_name is not None:
        text = text.replace('<robot name="panda"', f'<robot name="{robot_name}"', 1)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    out = Path(tempfile.gettempdir()) / f"{robot_name or 'panda'}_{digest}.urdf"
    if not out.exists():
        fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".urdf.tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, out)
    return out


def urdf_for_pybullet() -> Path:
    """A copy of the Panda URDF with absolute mesh paths (what PyBullet loads)."""
    return urdf_copy(None, absolute_meshes=True)
