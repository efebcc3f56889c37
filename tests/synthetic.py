"""Small hand-built object models for estimator tests (independent of the built-in tools)."""

import numpy as np
import trimesh

from multiscope.models.object_model import ObjectModel


class BoxSDF:
    """Exact signed distance of a box ``[lo, hi]`` (negative inside), with its gradient."""

    def __init__(self, lo, hi):
        self.c = (np.asarray(lo, float) + np.asarray(hi, float)) / 2
        self.half = (np.asarray(hi, float) - np.asarray(lo, float)) / 2

    def distance(self, p):
        """The signed distance alone (what a grasp check asks of many placed points; no gradient made)."""
        q = np.abs(np.asarray(p, float) - self.c) - self.half
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)

    def __call__(self, p):
        d = np.asarray(p, float) - self.c
        q = np.abs(d) - self.half
        outside = np.linalg.norm(np.maximum(q, 0), axis=1)
        inside = np.minimum(q.max(axis=1), 0)
        # Exact gradient: outside, along the offset from the nearest box point; inside, along the nearest face's normal.
        grad = np.zeros_like(d)
        k = np.argmax(q, axis=1)
        grad[np.arange(len(d)), k] = np.sign(d[np.arange(len(d)), k])
        out = outside > 0
        grad[out] = np.maximum(q[out], 0) * np.sign(d[out]) / outside[out, None]
        return outside + inside, grad


def box_model(lo=(-0.01, -0.005, -0.01), hi=(0.01, 0.005, 0.09), spacing=0.001, name="box") -> ObjectModel:
    """A box held at the origin, reaching out along +z, sampled on a regular grid on each face."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    points, normals, faces = [], [], []
    start = 0
    for axis in range(3):
        for side, value in ((-1, lo[axis]), (1, hi[axis])):
            others = [a for a in range(3) if a != axis]
            grids = [np.arange(lo[a] + spacing / 2, hi[a], spacing) for a in others]
            u, v = np.meshgrid(*grids, indexing="ij")
            p = np.zeros((u.size, 3))
            p[:, others[0]], p[:, others[1]], p[:, axis] = u.ravel(), v.ravel(), value
            n = np.zeros_like(p)
            n[:, axis] = side
            points.append(p)
            normals.append(n)
            faces.append(np.arange(start, start + len(p)))
            start += len(p)
    mesh = trimesh.creation.box(bounds=np.stack([lo, hi]))
    tip = np.array([(lo[0] + hi[0]) / 2, 0.0, hi[2]])
    return ObjectModel(name, mesh, np.concatenate(points), np.concatenate(normals), tuple(faces), BoxSDF(lo, hi),
                       grasp_width=float(hi[1] - lo[1]), tip=tip)


def _frame_with_z(z, roll):
    """A rotation whose z axis is ``z``, rolled by ``roll`` about it."""
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    return np.column_stack([c * x + s * y, -s * x + c * y, z])


def synthetic_observations(tool, probe, tool_pose, probe_pose, contacts, force=3.0, W_T_Et=None, seed=0):
    """Observations of pokes without a simulator, from the analytic wrench ``[f; r x f]``.

    ``contacts`` is a list of (point_O, outward normal_O) on the tool. The probe's tip
    touches each point with its +z along -normal (the roll varies per action).
    Returns ``(observations, truth_contacts_W)``.
    """
    from multiscope.estimator.observations import ActionObservation
    from multiscope.transforms import invert, pose2d_to_matrix

    rng = np.random.default_rng(seed)
    W_T_Et = np.eye(4) if W_T_Et is None else W_T_Et
    W_T_Ot = W_T_Et @ pose2d_to_matrix(np.asarray(tool_pose, float))
    E_T_Op = pose2d_to_matrix(np.asarray(probe_pose, float))
    whitening = np.diag([1 / 0.05] * 3 + [1 / 0.004] * 3)
    observations, contacts_W = [], []
    for point_O, normal_O in contacts:
        c_W = W_T_Ot[:3, :3] @ np.asarray(point_O, float) + W_T_Ot[:3, 3]
        n_W = W_T_Ot[:3, :3] @ np.asarray(normal_O, float)
        W_T_Op = np.eye(4)
        W_T_Op[:3, :3] = _frame_with_z(-n_W, rng.uniform(-0.5, 0.5))
        W_T_Op[:3, 3] = c_W - W_T_Op[:3, :3] @ probe.tip
        W_T_Ep = W_T_Op @ invert(E_T_Op)
        wrenches = {}
        for arm, W_T_E, f_W in (("tool", W_T_Et, -force * n_W), ("probe", W_T_Ep, force * n_W)):
            E_T_W = invert(W_T_E)
            r = E_T_W[:3, :3] @ c_W + E_T_W[:3, 3]
            f = E_T_W[:3, :3] @ f_W
            wrenches[arm] = np.concatenate([f, np.cross(r, f)])
        observations.append(ActionObservation({"tool": W_T_Et, "probe": W_T_Ep}, wrenches,
                                              {"tool": whitening, "probe": whitening}))
        contacts_W.append(c_W)
    return observations, np.array(contacts_W)


def probe_model():
    """A thin probe: a 6 x 6 mm bar 8 cm long, its flat end (the tip) at z = 0.08."""
    model = box_model(lo=(-0.003, -0.003, -0.01), hi=(0.003, 0.003, 0.08), spacing=0.001, name="bar_probe")
    return model


def box_objects(config, half_widths=(0.01, 0.01, float(np.deg2rad(10.0)))):
    """The box tool and the bar probe, and the estimator's view of each (arm -> ObjectSetup) under a prior
    box of ``half_widths`` (m, m, rad): ``(tool, probe, objects)``."""
    from multiscope.estimator.api import object_setup
    from multiscope.prior import PoseBox

    tool, probe = box_model(), probe_model()
    prior = PoseBox(*half_widths)
    objects = {"tool": object_setup(tool, tool.grasp_width, config, prior),
               "probe": object_setup(probe, probe.grasp_width, config, prior)}
    return tool, probe, objects


def any_grasp(model):
    """A grasp rule that takes every pose: ``GraspRule(tolerance=inf, min_pad_coverage=0)`` without asking the
    SDF at the hand's points (whose answer could not change the verdict)."""
    from multiscope.robot.hand import GraspRule, GraspVerdict

    class AnyGrasp(GraspRule):
        def verdict(self, poses):
            n = len(np.atleast_2d(poses))
            return GraspVerdict(np.ones(n, dtype=bool), np.ones(n), np.zeros(n))

    return AnyGrasp(model.sdf, model.grasp_width, tolerance=np.inf, min_pad_coverage=0.0)
