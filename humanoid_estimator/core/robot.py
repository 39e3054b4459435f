"""The robot: URDF loaded once into Pinocchio with a free-flyer root, frames resolved at start-up.

Names follow Pinocchio: ``oMb`` is the world-from-base placement, ``bMf`` base-from-foot,
``R_base_imu`` the rotation taking IMU-frame vectors into the base frame.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.errors import ModelError

FEET = ('left', 'right')


def _package_roots() -> list[Path]:
    """Return the ``share`` directories that ``package://`` URLs are resolved against."""
    roots: list[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            roots.append(Path(prefix) / 'share')
    # Pinocchio and example-robot-data wheels install under <site-packages>/cmeel.prefix.
    for entry in sys.path:
        candidate = Path(entry) / 'cmeel.prefix' / 'share'
        if candidate.is_dir():
            roots.append(candidate)
    return roots


def resolve_urdf(spec: str, base_dir: Path | None = None) -> Path:
    """Resolve a URDF reference to an existing file.

    Args:
        spec: A path (absolute, or relative to ``base_dir``) or ``package://PKG/relative``.
        base_dir: Directory for relative paths (the config file's directory).

    Returns:
        Absolute path of the URDF.

    Raises:
        ModelError: The file or the package cannot be found.

    """
    if spec.startswith('package://'):
        package, _, rel = spec[len('package://'):].partition('/')
        for root in _package_roots():
            candidate = root / package / rel
            if candidate.is_file():
                return candidate
        raise ModelError(f'URDF {spec!r} not found: package {package!r} is not installed '
                         f'or has no {rel!r}')
    path = Path(spec)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    if not path.is_file():
        raise ModelError(f'URDF file not found: {path}')
    return path.resolve()


def package_dirs_for(urdf: Path) -> list[str]:
    """Return directories that resolve the URDF's ``package://`` mesh paths (for loaders)."""
    return [str(r) for r in _package_roots()] + [str(urdf.parent)]


@dataclass(frozen=True)
class FootFrames:
    """Frame ids of one foot.

    Attributes:
        name: 'left' or 'right'.
        frame: Name of the sole (contact) frame.
        frame_id: Pinocchio frame id of the sole.
        joint_id: Pinocchio joint the sole is attached to.

    """

    name: str
    frame: str
    frame_id: int
    joint_id: int


class RobotModel:
    """A floating-base Pinocchio model of the robot with every configured frame resolved.

    Args:
        config: The estimator config (urdf, frames, locked joints, gravity).

    Raises:
        ModelError: Unreadable URDF, or a configured frame or joint that the model lacks
            (the message names it).

    """

    def __init__(self, config: Config):
        self.urdf_path = resolve_urdf(config['urdf'], config.base_dir)
        try:
            full = pin.buildModelFromUrdf(str(self.urdf_path), pin.JointModelFreeFlyer())
        except (RuntimeError, ValueError) as err:
            raise ModelError(f'cannot parse URDF {self.urdf_path}: {err}') from err
        self.full_model = full
        locked = [j for j in config['locked_joints'] if j]
        if locked:
            q_ref = pin.neutral(full)
            ids = []
            for name, value in zip(locked, config['locked_positions'], strict=True):
                if not full.existJointName(name):
                    raise ModelError(f'locked joint {name!r} is not in {self.urdf_path.name}')
                jid = full.getJointId(name)
                q_ref[full.joints[jid].idx_q] = value
                ids.append(jid)
            model = pin.buildReducedModel(full, ids, q_ref)
        else:
            model = full
        model.gravity = pin.Motion(np.array([0.0, 0.0, -config['gravity'], 0.0, 0.0, 0.0]))
        self.model: pin.Model = model
        self.gravity = float(config['gravity'])
        self.mass = float(sum(inertia.mass for inertia in model.inertias))

        self.base_frame = config['base_frame']
        self.base_frame_id = self.frame_id(self.base_frame)
        if model.frames[self.base_frame_id].parentJoint != 1:
            raise ModelError(f'base frame {self.base_frame!r} is not attached to the root link')
        # Placement of the base frame in the root joint frame (identity for Talos' base_link).
        self.jMb: pin.SE3 = model.frames[self.base_frame_id].placement

        self.imu_frame = config['imu.frame']
        self.imu_frame_id = self.frame_id(self.imu_frame)
        self.feet: dict[str, FootFrames] = {}
        for foot in FEET:
            name = config[f'feet.{foot}.frame']
            fid = self.frame_id(name)
            self.feet[foot] = FootFrames(foot, name, fid, model.frames[fid].parentJoint)

        # Actuated joints: every joint after the free flyer, in Pinocchio order.
        self.joint_names: tuple[str, ...] = tuple(model.names[2:])
        for jid in range(2, model.njoints):
            if model.joints[jid].nq != 1 or model.joints[jid].nv != 1:
                raise ModelError(f'joint {model.names[jid]!r} is not a 1-dof joint; only '
                                 'revolute and prismatic joints are supported')
        self.nj = len(self.joint_names)
        self.joint_index = {name: i for i, name in enumerate(self.joint_names)}

    @property
    def nq(self) -> int:
        """Configuration size: 7 (base position, quaternion xyzw) + joints."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Velocity size: 6 (base twist) + joints."""
        return self.model.nv

    def create_data(self) -> pin.Data:
        """Return a new Pinocchio data object for this model (create once, reuse per tick)."""
        return self.model.createData()

    def frame_id(self, name: str) -> int:
        """Return the id of frame ``name``.

        Raises:
            ModelError: The URDF has no such frame.

        """
        if not self.model.existFrame(name):
            raise ModelError(f'frame {name!r} is not in the URDF {self.urdf_path.name}')
        return self.model.getFrameId(name)

    def frame_support_model(self, frame_ids: tuple[int, ...]
                            ) -> tuple[pin.Model, tuple[int, ...], np.ndarray]:
        """Return the model reduced to the joints that move these frames relative to the root.

        A frame's placement is the product of the joint placements along its support chain:
        the other joints (on Talos the arms, grippers and head, when the frames are the IMU,
        base and soles) do not change it, and ``pin.buildReducedModel`` locks them out. The
        frames keep their names and placements.

        Args:
            frame_ids: Frames of ``self.model``.

        Returns:
            The reduced model (the full one when every joint supports a frame), the frames'
            ids in it (same order), and the kept joints' indices in the joint vector (int64,
            ascending: the reduced model's joint order).

        """
        model = self.model
        keep = {0, 1}
        for fid in frame_ids:
            keep.update(model.supports[model.frames[fid].parentJoint])
        cols = np.array([model.joints[j].idx_v - 6 for j in range(2, model.njoints)
                         if j in keep], dtype=np.int64)
        if cols.size == self.nj:
            return model, tuple(frame_ids), cols
        locked = [j for j in range(2, model.njoints) if j not in keep]
        reduced = pin.buildReducedModel(model, locked, pin.neutral(model))
        if tuple(reduced.names[2:]) != tuple(self.joint_names[c] for c in cols):
            raise ModelError('the reduced kinematic model does not keep the joint order')
        ids = tuple(reduced.getFrameId(model.frames[fid].name, model.frames[fid].type)
                    for fid in frame_ids)
        return reduced, ids, cols

    def configuration(self, oMb: pin.SE3, joint_q: np.ndarray) -> np.ndarray:
        """Return q (nq) from the world-from-base placement and the joint positions."""
        oMj = oMb * self.jMb.inverse()
        q = np.empty(self.nq)
        q[:7] = pin.SE3ToXYZQUAT(oMj)
        q[7:] = joint_q
        return q

    def base_placement(self, q: np.ndarray) -> pin.SE3:
        """Return ``oMb``, the world-from-base placement, from q."""
        return pin.XYZQUATToSE3(q[:7]) * self.jMb

    def wrench_to_foot(self, sensor_frame: str, foot: str) -> np.ndarray:
        """Return the 6x6 matrix taking a wrench (force, torque) in ``sensor_frame`` to the sole.

        The sensor frame must be rigidly attached to the foot's joint (an ankle F/T sensor or
        the sole itself), so the transform is constant.

        Raises:
            ModelError: Unknown frame, or a frame not on the foot's link.

        """
        return _wrench_transform(self, sensor_frame, foot)


@lru_cache(maxsize=32)
def _wrench_transform(robot: RobotModel, sensor_frame: str, foot: str) -> np.ndarray:
    feet = robot.feet[foot]
    sid = robot.frame_id(sensor_frame)
    sensor = robot.model.frames[sid]
    if sensor.parentJoint != feet.joint_id:
        raise ModelError(f'wrench frame {sensor_frame!r} is not on the {foot} foot link')
    # fMs: sole-from-sensor. A wrench f_s in the sensor frame is f_f = fMs.act(f_s).
    fMs = robot.model.frames[feet.frame_id].placement.actInv(sensor.placement)
    # Pinocchio's dual action matrix is for (linear, angular) = (force, torque) ordering.
    return fMs.toDualActionMatrix().copy()
