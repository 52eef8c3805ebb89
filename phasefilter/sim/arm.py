"""A simulated KUKA iiwa 7-DoF arm in pybullet (DIRECT mode, no display).

:class:`ArmSimulator` owns two pybullet clients: a physics client with the arm, a pedestal,
the floor and a marker for the person's hand, and a kinematics client with a second copy
of the arm for inverse / forward kinematics that never disturbs the simulated one. Several
simulators can exist in one process; nothing is global. Use it as a context manager.

World frame: metres, z up; the arm's base is mounted at ``BASE_POSITION`` facing +x, the
person stands about 1 m in front of it (see :mod:`phasefilter.sim.human`).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_choice, check_float_array, check_scalar
from phasefilter.sim.limits import arm_limits

ARM_URDF = "kuka_iiwa/model.urdf"
BASE_POSITION = (0.0, 0.0, 0.6)
END_EFFECTOR_LINK = 6
N_JOINTS = 7
HOME = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 0.8, 0.0])
# looking at the workspace between the arm and the person from the person's right
CAMERA_EYE = (1.35, -1.25, 1.6)
CAMERA_TARGET = (0.5, 0.0, 0.95)


class UnreachableTargetError(ValueError):
    """An inverse-kinematics target the arm cannot reach within tolerance."""


@dataclass(frozen=True, slots=True)
class IKResult:
    """Outcome of :meth:`ArmSimulator.solve_ik`.

    Attributes
    ----------
    q : array, shape (7,)
        Joint angles (rad), inside the joint limits.
    position : array, shape (3,)
        End-effector position reached by ``q`` (m).
    error : float
        Distance from the target (m).
    reached : bool
        ``error <= tol``.
    """

    q: FloatArray
    position: FloatArray
    error: float
    reached: bool


def _pybullet() -> Any:
    import pybullet

    return pybullet


class ArmSimulator:
    """The arm, its kinematics and a TinyRenderer camera.

    Parameters
    ----------
    time_step : float
        Physics step (s).
    home : array_like, shape (7,), optional
        Home joint angles (rad); default ``HOME``.
    """

    def __init__(self, time_step: float = 1.0 / 250.0, home: ArrayLike | None = None) -> None:
        p = _pybullet()
        import pybullet_data

        self.time_step = check_scalar(time_step, "time_step", 0.0, strict_min=True)
        self.home = HOME.copy() if home is None else check_float_array(home, "home", ndim=1)
        if self.home.shape != (N_JOINTS,):
            raise ValueError(f"Expected home with shape (7,), got {self.home.shape}")
        self._p = p
        self._clients: list[int] = []
        try:
            self.client = self._connect(pybullet_data.getDataPath())
            self._kin = self._connect(pybullet_data.getDataPath())
            self.robot = p.loadURDF(
                ARM_URDF, BASE_POSITION, useFixedBase=True, physicsClientId=self.client
            )
            self._kin_robot = p.loadURDF(
                ARM_URDF, BASE_POSITION, useFixedBase=True, physicsClientId=self._kin
            )
            p.loadURDF("plane.urdf", physicsClientId=self.client)
            p.setGravity(0, 0, -9.81, physicsClientId=self.client)
            p.setTimeStep(self.time_step, physicsClientId=self.client)
            pedestal = p.createVisualShape(
                p.GEOM_BOX,
                halfExtents=[0.15, 0.15, 0.3],
                rgbaColor=[0.45, 0.45, 0.5, 1],
                physicsClientId=self.client,
            )
            p.createMultiBody(0, -1, pedestal, [0, 0, 0.3], physicsClientId=self.client)
            hand = p.createVisualShape(
                p.GEOM_SPHERE,
                radius=0.045,
                rgbaColor=[0.9, 0.2, 0.15, 1],
                physicsClientId=self.client,
            )
            self._hand = p.createMultiBody(
                0, -1, hand, [1.0, -0.25, 0.85], physicsClientId=self.client
            )
            info = [
                p.getJointInfo(self.robot, j, physicsClientId=self.client) for j in range(N_JOINTS)
            ]
            self.lower = np.array([i[8] for i in info])
            self.upper = np.array([i[9] for i in info])
            self.max_force = np.array([i[10] for i in info])
            self.urdf_velocity = np.array([i[11] for i in info])
            #: speed and acceleration limits (:mod:`phasefilter.sim.limits`)
            self.limits = arm_limits(self.urdf_velocity)
            if ((self.home < self.lower) | (self.home > self.upper)).any():
                raise ValueError("Expected home inside the joint limits")
            self.reset(self.home)
        except BaseException:
            self.close()
            raise

    def _connect(self, data_path: str) -> int:
        client = self._p.connect(self._p.DIRECT)
        self._clients.append(client)
        self._p.setAdditionalSearchPath(data_path, physicsClientId=client)
        return client

    # ------------------------------------------------------------- lifecycle
    def __enter__(self) -> ArmSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect both pybullet clients (idempotent)."""
        while self._clients:
            client = self._clients.pop()
            with contextlib.suppress(Exception):  # already disconnected
                self._p.disconnect(physicsClientId=client)

    # ------------------------------------------------------------ kinematics
    def check_joints(self, q: ArrayLike, name: str = "q") -> FloatArray:
        """``q`` as a (7,) array inside the joint limits, else ``ValueError``."""
        q = check_float_array(q, name, ndim=1)
        if q.shape != (N_JOINTS,):
            raise ValueError(f"Expected {name} with shape (7,), got {q.shape}")
        bad = (q < self.lower - 1e-9) | (q > self.upper + 1e-9)
        if bad.any():
            j = int(np.argmax(bad))
            raise ValueError(
                f"Expected {name} inside the joint limits, joint {j + 1} is {q[j]:.3f} rad, "
                f"limits [{self.lower[j]:.3f}, {self.upper[j]:.3f}]"
            )
        return q

    def _set_kin(self, q: FloatArray) -> None:
        for j in range(N_JOINTS):
            self._p.resetJointState(self._kin_robot, j, float(q[j]), physicsClientId=self._kin)

    def forward_kinematics(self, q: ArrayLike) -> FloatArray:
        """End-effector positions.

        Parameters
        ----------
        q : array_like, shape (7,) or (n, 7)
            Joint angles (rad).

        Returns
        -------
        array, shape (3,) or (n, 3), metres
        """
        q = np.asarray(q, dtype=np.float64)
        rows = np.atleast_2d(q)
        out = np.empty((rows.shape[0], 3))
        for i, row in enumerate(rows):
            self._set_kin(row)
            state = self._p.getLinkState(
                self._kin_robot,
                END_EFFECTOR_LINK,
                computeForwardKinematics=True,
                physicsClientId=self._kin,
            )
            out[i] = state[4]
        return out[0] if q.ndim == 1 else out

    def solve_ik(
        self,
        target: ArrayLike,
        seed: ArrayLike | None = None,
        tol: float = 0.01,
        on_unreachable: str = "raise",
        iterations: int = 5,
    ) -> IKResult:
        """Joint angles that put the end effector at ``target``, within the joint limits.

        pybullet's damped least-squares IK is run from ``seed`` (default home) with the
        null space pulled towards home, so nearby targets get nearby solutions; the result
        is clipped to the limits and refined ``iterations`` times, then checked by forward
        kinematics.

        Parameters
        ----------
        target : array_like, shape (3,)
            Metres, world frame.
        seed : array_like, shape (7,), optional
        tol : float
            Accepted position error (m).
        on_unreachable : {"raise", "nearest"}
            ``"raise"``: :class:`UnreachableTargetError` if the error exceeds ``tol``;
            ``"nearest"``: return the nearest solution found with ``reached=False``.

        Returns
        -------
        IKResult
        """
        target = check_float_array(target, "target", ndim=1)
        if target.shape != (3,):
            raise ValueError(f"Expected target with shape (3,), got {target.shape}")
        check_choice(on_unreachable, "on_unreachable", ("raise", "nearest"))
        q = self.home.copy() if seed is None else self.check_joints(seed, "seed").copy()
        ranges = (self.upper - self.lower).tolist()
        best = None
        for _ in range(iterations):
            self._set_kin(q)
            sol = self._p.calculateInverseKinematics(
                self._kin_robot,
                END_EFFECTOR_LINK,
                target.tolist(),
                lowerLimits=self.lower.tolist(),
                upperLimits=self.upper.tolist(),
                jointRanges=ranges,
                restPoses=self.home.tolist(),
                maxNumIterations=200,
                residualThreshold=1e-6,
                physicsClientId=self._kin,
            )
            q = np.clip(np.array(sol[:N_JOINTS]), self.lower, self.upper)
            position = self.forward_kinematics(q)
            error = float(np.linalg.norm(position - target))
            if best is None or error < best.error:
                best = IKResult(q, position, error, error <= tol)
            if error <= 1e-4:
                break
        assert best is not None
        if not best.reached and on_unreachable == "raise":
            raise UnreachableTargetError(
                f"Target {np.round(target, 3).tolist()} m is out of reach within {tol} m: "
                f"the nearest pose inside the joint limits ends {best.error:.3f} m away"
            )
        return best

    # --------------------------------------------------------------- physics
    def reset(self, q: ArrayLike) -> None:
        """Place the arm at ``q`` at rest (kinematic reset) and hold it there."""
        q = self.check_joints(q)
        for j in range(N_JOINTS):
            self._p.resetJointState(self.robot, j, float(q[j]), 0.0, physicsClientId=self.client)
        self.command(q)

    def command(self, q: ArrayLike) -> None:
        """Position-control targets for the 7 joints (clipped to the limits)."""
        q = np.clip(np.asarray(q, dtype=np.float64), self.lower, self.upper)
        self._p.setJointMotorControlArray(
            self.robot,
            list(range(N_JOINTS)),
            self._p.POSITION_CONTROL,
            targetPositions=q.tolist(),
            forces=self.max_force.tolist(),
            positionGains=[0.3] * N_JOINTS,
            physicsClientId=self.client,
        )

    def step(self, n_steps: int = 1) -> None:
        """Advance the physics by ``n_steps`` time steps."""
        for _ in range(n_steps):
            self._p.stepSimulation(physicsClientId=self.client)

    def joints(self) -> FloatArray:
        """Current joint angles of the simulated arm, array shape (7,) (rad)."""
        states = self._p.getJointStates(
            self.robot, list(range(N_JOINTS)), physicsClientId=self.client
        )
        return np.array([s[0] for s in states])

    def end_effector(self) -> FloatArray:
        """Current end-effector position of the simulated arm, array shape (3,) (m)."""
        state = self._p.getLinkState(
            self.robot,
            END_EFFECTOR_LINK,
            computeForwardKinematics=True,
            physicsClientId=self.client,
        )
        return np.array(state[4])

    def set_hand(self, position: ArrayLike) -> None:
        """Move the marker of the person's hand (m); NaN hides nothing, it keeps the marker."""
        position = np.asarray(position, dtype=np.float64)
        if np.isfinite(position).all():
            self._p.resetBasePositionAndOrientation(
                self._hand, position.tolist(), [0, 0, 0, 1], physicsClientId=self.client
            )

    # ------------------------------------------------------------- rendering
    def camera(self, width: int, height: int) -> tuple[FloatArray, FloatArray]:
        """View and projection matrices (4, 4) of the default camera."""
        view = self._p.computeViewMatrix(CAMERA_EYE, CAMERA_TARGET, [0, 0, 1])
        proj = self._p.computeProjectionMatrixFOV(45.0, width / height, 0.1, 6.0)
        return (np.array(view).reshape(4, 4, order="F"), np.array(proj).reshape(4, 4, order="F"))

    def render(self, width: int = 320, height: int = 240) -> NDArray[np.uint8]:
        """An RGB frame from pybullet's TinyRenderer (CPU only).

        Returns
        -------
        array of uint8, shape (height, width, 3)
        """
        view, proj = self.camera(width, height)
        _, _, rgba, _, _ = self._p.getCameraImage(
            width,
            height,
            view.flatten(order="F").tolist(),
            proj.flatten(order="F").tolist(),
            renderer=self._p.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    def project(self, points: ArrayLike, width: int = 320, height: int = 240) -> FloatArray:
        """Pixel coordinates (x right, y down) of world points in the default camera.

        Parameters
        ----------
        points : array_like, shape (n, 3)

        Returns
        -------
        array, shape (n, 2)
        """
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        view, proj = self.camera(width, height)
        clip = (proj @ view @ np.hstack([pts, np.ones((pts.shape[0], 1))]).T).T
        ndc = clip[:, :3] / clip[:, 3:4]
        return np.stack([(ndc[:, 0] + 1) * 0.5 * width, (1 - ndc[:, 1]) * 0.5 * height], axis=1)
