"""Analytic arms for the storage tests: a pendulum (closed form) and a 2-link arm (pinocchio.rnea).

The torques are inverse dynamics plus viscous ``b v`` and Coulomb ``A sgn(v)``
friction, so the energy the arm dissipated is the friction work, known in
closed form along the trajectories below.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
G = 9.81

# The pendulum: a link of mass M whose centre of mass is L below the joint (about y), inertia IC about it.
M, L, IC = 1.5, 0.4, 0.02
J = IC + M * L * L

PENDULUM_URDF = f"""<?xml version="1.0"?>
<robot name="pendulum">
  <link name="base"/>
  <link name="rod">
    <inertial>
      <origin xyz="0 0 {-L}"/>
      <mass value="{M}"/>
      <inertia ixx="{IC}" iyy="{IC}" izz="{IC}" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <joint name="hinge" type="revolute">
    <parent link="base"/>
    <child link="rod"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.2" upper="3.2" effort="100" velocity="20"/>
  </joint>
</robot>
"""

# The 2-link arm: shoulder and elbow about y, links of length 1 m and 0.8 m, masses at their middles,
# and a wrist joint the log does not carry (held at zero).
ARM_URDF = """<?xml version="1.0"?>
<robot name="arm2">
  <link name="base"/>
  <link name="upper">
    <inertial><origin xyz="0 0 -0.5"/><mass value="2.0"/>
      <inertia ixx="0.17" iyy="0.17" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="fore">
    <inertial><origin xyz="0 0 -0.4"/><mass value="1.2"/>
      <inertia ixx="0.065" iyy="0.065" izz="0.005" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="hand">
    <inertial><origin xyz="0 0 -0.05"/><mass value="0.3"/>
      <inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/><axis xyz="0 1 0"/>
    <limit lower="-3.2" upper="3.2" effort="200" velocity="20"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="upper"/><child link="fore"/><origin xyz="0 0 -1.0"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="wrist" type="revolute">
    <parent link="fore"/><child link="hand"/><origin xyz="0 0 -0.8"/><axis xyz="1 0 0"/>
    <limit lower="-3.2" upper="3.2" effort="50" velocity="20"/>
  </joint>
</robot>
"""


def sine_motion(t: FloatArray, c: float, a: float, w: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``q = c + a cos(w t)``: starts at rest; returns q, qd, qdd."""
    return c + a * np.cos(w * t), -a * w * np.sin(w * t), -a * w * w * np.cos(w * t)


def viscous_work(t: FloatArray, a: float, w: float, b: float) -> FloatArray:
    """``b * integral_0^t qd^2`` for ``qd = -a w sin(w t)``, in closed form."""
    return b * a * a * w * w * (t / 2 - np.sin(2 * w * t) / (4 * w))


def coulomb_work(t: FloatArray, a: float, w: float, amp: float) -> FloatArray:
    """``A * integral_0^t |qd|`` for ``q = c + a cos(w t)``: A times the angle travelled, in closed form."""
    k = np.floor(w * t / np.pi)
    return amp * (2 * a * k + a * np.abs(np.cos(k * np.pi) - np.cos(w * t)))


def pendulum_torque(q: FloatArray, qd: FloatArray, qdd: FloatArray, b: float, amp: float) -> FloatArray:
    """Inverse dynamics of the pendulum in closed form plus friction (the torque the actuator applies)."""
    return J * qdd + M * G * L * np.sin(q) + b * qd + amp * np.sign(qd)


def pendulum_storage(q: FloatArray, qd: FloatArray) -> FloatArray:
    """Kinetic plus potential energy of the pendulum in closed form (height of the mass: -L cos q)."""
    return 0.5 * J * qd * qd - M * G * L * np.cos(q)


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path
