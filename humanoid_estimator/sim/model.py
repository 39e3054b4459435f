"""The simulated robot: a MuJoCo model built from the estimator's URDF with ``MjSpec``.

The URDF's meshes are dropped; ``MjSpec`` then adds a free joint on the root link, a floor, one
box per sole (the only colliding geoms), a torque-controlled motor per joint and the sensors
(accelerometer and gyro at the IMU frame, force/torque at each sole, joint position, velocity
and actuator force). The URDF import's silent effort and position limits are switched off, so
MuJoCo's joint space dynamics matches Pinocchio's model of the same file (a test checks it).

Conventions met on the way: MuJoCo quaternions are (w, x, y, z), Pinocchio's (x, y, z, w);
MuJoCo's free-joint linear velocity is in the world frame, Pinocchio's in the base frame; the
joint order differs, so joints are mapped by name.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from humanoid_estimator.core.errors import ModelError
from humanoid_estimator.core.robot import FEET, RobotModel

# Sole collision box (Talos foot, as in example-robot-data's talos_reduced_box.urdf) [m].
SOLE_SIZE = (0.21, 0.13, 0.02)
# Contact: stiff, nearly hard contact so that a loaded foot does not sink (time constant [s],
# damping ratio) and (dmin, dmax, width [m]); sliding, torsional [m] and rolling friction.
CONTACT_SOLREF = (0.004, 1.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.001)
CONTACT_FRICTION = (1.0, 0.03, 0.0001)
TIMESTEP = 1.0e-3   # physics and control period [s]


@dataclass(frozen=True)
class SimOptions:
    """Physical options of the simulated robot.

    Attributes:
        mass_scale: Factor on every link mass and inertia (model mismatch; the estimator keeps
            the URDF) [-].
        friction: Sliding friction coefficient of the soles on the floor [-].
        timestep: Physics period [s].

    """

    mass_scale: float = 1.0
    friction: float = CONTACT_FRICTION[0]
    timestep: float = TIMESTEP


def _urdf_without_meshes(urdf: Path) -> str:
    text = urdf.read_text()
    text = re.sub(r'<visual\b.*?</visual>|<collision\b.*?</collision>', '', text, flags=re.S)
    # Keep fixed links (soles, imu_link) as bodies of their own: they carry sites and sensors.
    compiler = ('<mujoco><compiler discardvisual="true" fusestatic="false" '
                'balanceinertia="false" strippath="true"/></mujoco>')
    head, sep, tail = text.partition('<link')
    if not sep:
        raise ModelError(f'URDF {urdf} has no <link>')
    return head + compiler + sep + tail


def build_spec(robot: RobotModel, options: SimOptions = SimOptions()) -> mujoco.MjSpec:
    """Return the MuJoCo spec of the robot standing on a floor.

    Args:
        robot: The estimator's robot model (URDF path, frames, gravity).
        options: Physical options of the simulated robot.

    Returns:
        An uncompiled ``MjSpec``.

    Raises:
        ModelError: MuJoCo cannot read the URDF, or it lacks a configured frame.

    """
    try:
        spec = mujoco.MjSpec.from_string(_urdf_without_meshes(robot.urdf_path))
    except Exception as err:  # MuJoCo raises ValueError with its parser's message
        raise ModelError(f'MuJoCo cannot load {robot.urdf_path}: {err}') from err
    spec.option.timestep = options.timestep
    spec.option.gravity = [0.0, 0.0, -robot.gravity]
    # Semi-implicit Euler: v_k+1 = v_k + dt qacc_k exactly (no damping to treat implicitly), so
    # the logged motion differentiates to the accelerations the sensors saw (implicitfast
    # departs from it by up to 1e-4 m/s^2 at contact changes).
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL

    bodies = {b.name: b for b in spec.bodies}
    root_name = robot.model.frames[robot.base_frame_id].name
    root_link = _root_link(robot)
    if root_link not in bodies:
        raise ModelError(f'MuJoCo model has no body {root_link!r} (base frame {root_name!r})')
    bodies[root_link].add_freejoint(name='root')

    for joint in spec.joints:
        if joint.type == mujoco.mjtJoint.mjJNT_FREE:
            continue
        # The URDF import turns <limit> into position and effort limits: disable both so the
        # simulated dynamics equals the rigid-body model (the controller stays within range).
        joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        joint.armature = 0.0
        joint.damping = np.zeros_like(np.asarray(joint.damping))
        joint.frictionloss = 0.0

    if options.mass_scale != 1.0:
        for body in spec.bodies:
            if body.name != 'world':
                body.mass = body.mass * options.mass_scale
                body.inertia = np.asarray(body.inertia) * options.mass_scale
                if body.fullinertia is not None and not np.isnan(body.fullinertia[0]):
                    body.fullinertia = np.asarray(body.fullinertia) * options.mass_scale

    floor = spec.worldbody.add_geom(name='floor', type=mujoco.mjtGeom.mjGEOM_PLANE,
                                    size=[0.0, 0.0, 0.05])
    floor.condim = 4
    floor.friction = [options.friction, CONTACT_FRICTION[1], CONTACT_FRICTION[2]]
    floor.solref = list(CONTACT_SOLREF)
    floor.solimp = [*CONTACT_SOLIMP, 0.5, 2.0]

    for foot in FEET:
        sole = robot.feet[foot].frame
        if sole not in bodies:
            raise ModelError(f'MuJoCo model has no body for sole frame {sole!r}')
        body = bodies[sole]
        half = [s / 2.0 for s in SOLE_SIZE]
        # The box's lower face lies in the sole frame's xy plane.
        geom = body.add_geom(name=f'{foot}_sole', type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
                             pos=[0.0, 0.0, half[2]], mass=0.0)
        geom.condim = 4
        geom.friction = [options.friction, CONTACT_FRICTION[1], CONTACT_FRICTION[2]]
        geom.solref = list(CONTACT_SOLREF)
        geom.solimp = [*CONTACT_SOLIMP, 0.5, 2.0]
        body.add_site(name=f'{foot}_sole_site')
        for kind, suffix in ((mujoco.mjtSensor.mjSENS_FORCE, 'force'),
                             (mujoco.mjtSensor.mjSENS_TORQUE, 'torque')):
            sensor = spec.add_sensor(name=f'{foot}_{suffix}', type=kind)
            sensor.objtype = mujoco.mjtObj.mjOBJ_SITE
            sensor.objname = f'{foot}_sole_site'

    imu = robot.imu_frame
    if imu not in bodies:
        raise ModelError(f'MuJoCo model has no body for IMU frame {imu!r}')
    bodies[imu].add_site(name='imu_site')
    for kind, name in ((mujoco.mjtSensor.mjSENS_ACCELEROMETER, 'accelerometer'),
                       (mujoco.mjtSensor.mjSENS_GYRO, 'gyro')):
        sensor = spec.add_sensor(name=name, type=kind)
        sensor.objtype = mujoco.mjtObj.mjOBJ_SITE
        sensor.objname = 'imu_site'

    for name in robot.joint_names:
        actuator = spec.add_actuator(name=name, target=name,
                                     trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_motor()
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    for name in robot.joint_names:
        for kind, prefix in ((mujoco.mjtSensor.mjSENS_JOINTPOS, 'q'),
                             (mujoco.mjtSensor.mjSENS_JOINTVEL, 'v'),
                             (mujoco.mjtSensor.mjSENS_ACTUATORFRC, 'tau')):
            sensor = spec.add_sensor(name=f'{prefix}_{name}', type=kind)
            if kind == mujoco.mjtSensor.mjSENS_ACTUATORFRC:
                sensor.objtype = mujoco.mjtObj.mjOBJ_ACTUATOR
            else:
                sensor.objtype = mujoco.mjtObj.mjOBJ_JOINT
            sensor.objname = name
    return spec


def _root_link(robot: RobotModel) -> str:
    """Return the URDF link on the free flyer (the body that gets MuJoCo's free joint)."""
    model = robot.model
    for frame in model.frames:
        if frame.parentJoint == 1 and frame.type == pin.FrameType.BODY:
            return frame.name
    raise ModelError('no link is attached to the free flyer')


class SimModel:
    """A compiled MuJoCo model with its index maps to the Pinocchio model.

    Args:
        robot: The estimator's robot model.
        options: Physical options of the simulated robot.

    Attributes:
        model: The ``mujoco.MjModel``.
        qadr: MuJoCo qpos address of each joint, in Pinocchio joint order (nj).
        dadr: MuJoCo qvel address of each joint, in Pinocchio joint order (nj).
        act: MuJoCo actuator index of each joint, in Pinocchio joint order (nj).

    """

    def __init__(self, robot: RobotModel, options: SimOptions = SimOptions()):
        self.robot = robot
        self.options = options
        spec = build_spec(robot, options)
        try:
            self.model = spec.compile()
        except Exception as err:
            raise ModelError(f'MuJoCo cannot compile the model of {robot.urdf_path}: '
                             f'{err}') from err
        m = self.model
        self.root_body = m.joint('root').bodyid[0]
        self.qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in robot.joint_names])
        self.dadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in robot.joint_names])
        self.act = np.array([m.actuator(n).id for n in robot.joint_names])
        self.sole_geoms = {f: m.geom(f'{f}_sole').id for f in FEET}
        self.floor_geom = m.geom('floor').id
        self.sole_bodies = {f: m.geom(f'{f}_sole').bodyid[0] for f in FEET}

        def span(name: str) -> slice:
            sid = m.sensor(name).id
            adr = m.sensor_adr[sid]
            return slice(adr, adr + m.sensor_dim[sid])

        self.s_accel = span('accelerometer')
        self.s_gyro = span('gyro')
        self.s_force = {f: span(f'{f}_force') for f in FEET}
        self.s_torque = {f: span(f'{f}_torque') for f in FEET}
        self.s_q = np.array([m.sensor_adr[m.sensor(f'q_{n}').id] for n in robot.joint_names])
        self.s_v = np.array([m.sensor_adr[m.sensor(f'v_{n}').id] for n in robot.joint_names])
        self.s_tau = np.array([m.sensor_adr[m.sensor(f'tau_{n}').id]
                               for n in robot.joint_names])
        self.mass = float(np.sum(m.body_mass))

    def set_state(self, data: mujoco.MjData, q: np.ndarray, v: np.ndarray) -> None:
        """Set MuJoCo's state from Pinocchio's q (xyzw quaternion) and v (base-frame twist)."""
        data.qpos[:3] = q[:3]
        data.qpos[3:7] = q[[6, 3, 4, 5]]
        data.qpos[self.qadr] = q[7:]
        rot = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        data.qvel[:3] = rot @ v[:3]
        data.qvel[3:6] = v[3:6]
        data.qvel[self.dadr] = v[6:]

    def pin_state(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Return Pinocchio's (q, v) of MuJoCo's current state."""
        q = np.empty(self.robot.nq)
        q[:3] = data.qpos[:3]
        q[3:7] = data.qpos[[4, 5, 6, 3]]
        q[7:] = data.qpos[self.qadr]
        v = np.empty(self.robot.nv)
        rot = pin.Quaternion(data.qpos[3], data.qpos[4], data.qpos[5],
                             data.qpos[6]).toRotationMatrix()
        v[:3] = rot.T @ data.qvel[:3]
        v[3:6] = data.qvel[3:6]
        v[6:] = data.qvel[self.dadr]
        return q, v

    def velocity_map(self, data: mujoco.MjData) -> np.ndarray:
        """Return T (nv x nv) with qvel_mujoco[perm] = T v_pinocchio, see ``dof_perm``."""
        n = self.robot.nv
        t = np.eye(n)
        t[:3, :3] = pin.Quaternion(data.qpos[3], data.qpos[4], data.qpos[5],
                                   data.qpos[6]).toRotationMatrix()
        return t

    @property
    def dof_perm(self) -> np.ndarray:
        """MuJoCo dof index of each Pinocchio velocity index (nv)."""
        return np.concatenate([np.arange(6), self.dadr])

    def foot_contact_force(self, data: mujoco.MjData) -> dict[str, float]:
        """Return the total normal force [N] of floor contacts on each sole (after mj_step2)."""
        out = {f: 0.0 for f in FEET}
        buf = np.zeros(6)
        by_geom = {g: f for f, g in self.sole_geoms.items()}
        for i in range(data.ncon):
            con = data.contact[i]
            foot = by_geom.get(con.geom1, by_geom.get(con.geom2))
            if foot is None:
                continue
            mujoco.mj_contactForce(self.model, data, i, buf)
            out[foot] += buf[0]
        return out
