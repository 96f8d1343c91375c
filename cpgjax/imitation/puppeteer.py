"""The scripted puppeteer's hands: a receding-horizon visual servo that plays the hand-held controls.

Each frame it thinks one moment ahead: "if I held the bars here for the next ``horizon`` frames, where
would the palms go?", tries that on a copy of the physics for the current poses and for small nudges of
each control, and takes one damped Gauss-Newton step toward the path's points at mid-horizon and
horizon. Looking ahead compensates the arm's swing lag, so the drawn loop keeps the path's shape at the
path's pace.
"""
from __future__ import annotations

import mujoco
import numpy as np

from cpgjax.imitation.mentor_config import MentorConfig
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet


def bar_pose(c):
    """Bar pose from (x, y, z, roll about the camera axis, yaw about the vertical)."""
    x, y, z, roll, yaw = c
    qr = np.array([np.cos(roll / 2), 0.0, np.sin(roll / 2), 0.0])
    qy = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    q = np.empty(4)
    mujoco.mju_mulQuat(q, qy, qr)
    return (x, y, z), q


def mirror_pose(c):
    """The mirror image (x -> -x) of a control pose (x, y, z, roll, yaw)."""
    x, y, z, roll, yaw = c
    return np.array([-x, y, z, -roll, -yaw])


class Puppeteer:
    """Receding-horizon visual servo on a copy of the physics, over the poses
    of all the controls it holds (5 numbers each) and all the palms they move."""

    def __init__(self, env: menv.Env, config: MentorConfig, command, limbs):
        self.env, self.config = env, config
        self.m = env.mj_model
        self.scratch = mujoco.MjData(self.m)
        self.command = np.asarray(command, np.float64)
        self.controls = [limb.control for limb in limbs]
        self.sites = [limb.marker for limb in limbs]
        n = len(limbs)
        self.delta = np.tile([0.002, 0.002, 0.002, 0.02, 0.02], n)  # finite-difference nudges: m, m, m, rad, rad
        self.step_max = np.tile(config.max_speed * env.config.control_dt * np.array([1.0, 1.0, 1.0, 10.0, 10.0]), n)
        self.free = np.tile([1.0, float(config.use_depth), 1.0, 1.0, float(config.use_yaw)], n)
        # Entries of palm k in a (mid-horizon, horizon) residual of all palms.
        self.palm_rows = [np.r_[2 * k: 2 * k + 2, 2 * n + 2 * k: 2 * n + 2 * k + 2] for k in range(n)]

    def pose(self, data, c):
        for k, name in enumerate(self.controls):
            menv.set_mentor(self.m, data, *bar_pose(c[5 * k: 5 * k + 5]), control=name)

    def palms(self, data):
        return puppet.project_markers(self.m, data, self.sites)

    def frame(self, data, c):
        """One camera frame of the real physics with the controls at c (the imitator's servos held)."""
        self.pose(data, c)
        data.ctrl[:] = self.command
        for _ in range(self.env.substeps):
            mujoco.mj_step(self.m, data)

    def take_up_slack(self, data, c):
        """Lift each control until its palm starts to rise (at most 3 s): with slack strings no move of a
        control shows. Returns the controls' poses then."""
        dt = self.env.config.control_dt
        rate = 1.0 / dt
        n = len(self.controls)
        hang = self.palms(data).reshape(-1, 2)
        lift = np.tile([0.0, 0.0, 0.5 * self.config.max_speed * dt, 0.0, 0.0], (n, 1))
        slack = np.ones(n, bool)
        for _ in range(int(round(3.0 * rate))):
            slack &= np.linalg.norm(self.palms(data).reshape(-1, 2) - hang, axis=1) <= 2.0
            if not slack.any():
                break
            c = c + (lift * slack[:, None]).reshape(-1)
            self.frame(data, c)
        return c

    def _hold(self, data, c, frames):
        """Palm pixels at mid-horizon and horizon if the controls are held at c."""
        m = self.m
        mujoco.mj_copyData(self.scratch, m, data)
        self.pose(self.scratch, c)
        self.scratch.ctrl[:] = self.command
        out = []
        mid = max(1, frames // 2)
        for f in range(1, frames + 1):
            for _ in range(self.env.substeps):
                mujoco.mj_step(m, self.scratch)
            if f == mid or f == frames:
                out.append(self.palms(self.scratch))
        return np.concatenate(out)

    def act(self, data, c, goal_mid, goal_end):
        h = self.config.horizon
        goal = np.concatenate([goal_mid, goal_end])
        r0 = self._hold(data, c, h) - goal
        free = np.flatnonzero(self.free)
        dl = self.delta[free]
        eye = np.eye(len(c))
        jac = np.stack([(self._hold(data, c + eye[i] * self.delta[i], h) - goal - r0) / self.delta[i] for i in free], 1)
        # Scale the controls to their nudges so metres and radians weigh alike.
        js = jac * dl
        a = js.T @ js
        lam = self.config.damping * (np.trace(a) / len(free) + 1e-9)
        step = np.zeros(len(c))
        step[free] = -np.linalg.solve(a + lam * np.eye(len(free)), js.T @ r0) * dl
        step = np.clip(step, -self.step_max, self.step_max)
        # The linearisation breaks where a string goes slack or taut: a step
        # that predicts worse than standing still is halved, then dropped;
        # each control's step is judged by its own palm, so one arm's string
        # going taut does not hold the other arm back.
        before = self._per_palm(r0)
        kept = np.zeros(len(before), bool)
        for _ in range(3):
            kept |= self._per_palm(self._hold(data, c + step, h) - goal) < before
            if kept.all():
                return c + step
            step = np.where(np.repeat(kept, 5), step, 0.5 * step)
        return c + np.where(np.repeat(kept, 5), step, 0.0)

    def _per_palm(self, r):
        return np.array([np.sum(r[rows] ** 2) for rows in self.palm_rows])
