"""The whole plan: taskseq.plan against a straightforward numpy + Pinocchio Algorithm 1.

The peer is written for this comparison the way a researcher would write it: references from the
same GMR (taken from taskseq's PlanResult, so both optimize the same objective), blending, closed-
loop null-space IK with Pinocchio FK and Jacobians, the regularized joint covariance formed and
inverted densely, the variational KL per task, and PI^2. It first checks that its plain-IK cost
equals taskseq's (so the two compute the same thing), then times the same number of rollouts on a
reduced configuration (N = 301, 2 repetitions x 5 updates x 5 rollouts), one thread each.

    python benches/peers/plan_vs_numpy.py
"""

import json
import time

import numpy as np
import pinocchio as pin
from threadpoolctl import threadpool_limits

import taskseq
from common import ICUB, report


def reduced_schedule():
    cfg = json.loads((ICUB / "pick_and_clean_paper.json").read_text())
    cfg["robot"]["urdf"] = str(ICUB / "model.urdf")
    for t in cfg["tasks"]:
        t["demos"] = [str(ICUB / d) for d in t["demos"]]
    cfg["time"]["dt"] = 0.05
    cfg["optimizer"].update({"repetitions": 2, "updates": 5, "rollouts": 5, "noise_variance": 1e-4})
    return cfg


class NumpyPlanner:
    def __init__(self, r, cfg):
        self.model = pin.buildModelFromUrdf(str(ICUB / "model.urdf"))
        self.data = self.model.createData()
        self.fid = self.model.getFrameId("r_hand")
        self.qidx = [self.model.joints[self.model.getJointId(n)].idx_q for n in r.joint_names]
        self.vidx = [self.model.joints[self.model.getJointId(n)].idx_v for n in r.joint_names]
        self.t = r.t
        self.dt = cfg["time"]["dt"]
        refs = r.task_references()
        self.pi = r.activations
        self.qm = np.stack([refs[k]["q_mean"] for k in r.task_names])  # K, N, d
        self.qc = np.stack([refs[k]["q_cov"] for k in r.task_names])
        xm = np.stack([refs[k]["x_mean"] for k in r.task_names])
        xc = np.stack([refs[k]["x_cov"] for k in r.task_names])
        # Blending: precision-weighted product.
        n_steps = len(self.t)
        self.mu_bar = np.zeros((n_steps, 3))
        self.s_bar = np.zeros((n_steps, 3, 3))
        for n in range(n_steps):
            lam = np.zeros((3, 3))
            eta = np.zeros(3)
            for k in range(len(r.task_names)):
                if self.pi[n, k] > 0:
                    p = np.linalg.inv(xc[k, n])
                    lam += self.pi[n, k] * p
                    eta += self.pi[n, k] * p @ xm[k, n]
            self.s_bar[n] = np.linalg.inv(lam)
            self.mu_bar[n] = self.s_bar[n] @ eta
        self.q0 = r.q[0].copy()
        o = cfg["optimizer"]
        self.n_basis = o["basis"]["count"]
        c = np.linspace(self.t[0], self.t[-1], self.n_basis)
        h = 4 * np.log(2) / (c[1] - c[0]) ** 2
        e = -h * (self.t[:, None] - c[None, :]) ** 2
        e = np.exp(e - e.max(axis=1, keepdims=True))
        self.phi = e / e.sum(axis=1, keepdims=True)
        self.s2 = cfg["ik"]["null_variance"]

    def kl(self, m0, s0, m1, s1_inv, ld1):
        d = len(m0)
        diff = m1 - m0
        return 0.5 * (np.trace(s1_inv @ s0) + diff @ s1_inv @ diff + ld1 - np.linalg.slogdet(s0)[1] - d)

    def geometry(self, q):
        """The hand position, J' (J J')^-1 and the null-space projector at posture q."""
        qf = np.zeros(self.model.nq)
        qf[self.qidx] = q
        pin.forwardKinematics(self.model, self.data, qf)
        pin.updateFramePlacement(self.model, self.data, self.fid)
        J = pin.computeFrameJacobian(self.model, self.data, qf, self.fid, pin.LOCAL_WORLD_ALIGNED)[:3, self.vidx]
        jp = J.T @ np.linalg.inv(J @ J.T)
        return self.data.oMf[self.fid].translation.copy(), jp, np.eye(len(q)) - jp @ J

    def step_cost(self, n, q, jp, pn):
        """D_n: the per-task variational KL terms of posture q_n under the geometry of q_{n-1}."""
        sc = jp @ self.s_bar[n] @ jp.T + self.s2 * pn
        sc_inv = np.linalg.inv(sc)
        ld = np.linalg.slogdet(sc)[1]
        active = [k for k in range(self.pi.shape[1]) if self.pi[n, k] > 0]
        total = 0.0
        for k in active:
            lse = [np.log(self.pi[n, kk]) - self.kl(self.qm[k, n], self.qc[k, n], self.qm[kk, n], np.linalg.inv(self.qc[kk, n]), np.linalg.slogdet(self.qc[kk, n])[1]) for kk in active]
            m = max(lse)
            total += self.pi[n, k] * (m + np.log(np.sum(np.exp(np.array(lse) - m))) + self.kl(self.qm[k, n], self.qc[k, n], q, sc_inv, ld))
        return total

    def cost(self, theta):
        d = len(self.q0)
        theta = theta.reshape(self.n_basis, d)
        q = self.q0.copy()
        total = 0.0
        for n in range(1, len(self.t)):
            p, jp, pn = self.geometry(q)
            v = theta.T @ self.phi[n]
            q = q + jp @ (self.mu_bar[n] - p) + pn @ v * self.dt
            total += self.step_cost(n, q, jp, pn)
        return total

    def path_cost(self, q):
        """J_KL of a given joint trajectory (N, d) on the grid: each q_n under the geometry of q_{n-1}."""
        return sum(self.step_cost(n, q[n], *self.geometry(q[n - 1])[1:]) for n in range(1, len(self.t)))

    def pi2(self, reps, updates, rollouts, var, lam, seed=0):
        rng = np.random.default_rng(seed)
        dim = self.n_basis * len(self.q0)
        best = self.cost(np.zeros(dim))
        for _ in range(reps):
            theta = np.zeros(dim)
            for _ in range(updates):
                eps = rng.normal(0, np.sqrt(var), (rollouts, dim))
                costs = np.array([self.cost(theta + e) for e in eps])
                w = np.exp(-(costs - costs.min()) / lam)
                theta = theta + (w / w.sum()) @ eps
                best = min(best, self.cost(theta))
        return best


def main():
    cfg = reduced_schedule()
    with threadpool_limits(limits=1):
        runs, opt = [], []
        for _ in range(5):
            t0 = time.perf_counter()
            r = taskseq.plan(cfg, threads=1)
            runs.append(time.perf_counter() - t0)
            opt.append(r.summary()["timings"]["optimize_s"])
        t_ours, t_ours_opt = float(np.median(runs)), float(np.median(opt))
        peer = NumpyPlanner(r, cfg)
        c0 = peer.cost(np.zeros(peer.n_basis * len(peer.q0)))
        c1 = peer.cost(r.theta.ravel())
        rel = max(abs(c0 - r.cost_initial) / abs(r.cost_initial), abs(c1 - r.cost_final) / abs(r.cost_final))
        print(f"cost of Theta = 0: taskseq {r.cost_initial:.6f}, numpy+pinocchio {c0:.6f}; of the best Theta: {r.cost_final:.6f} vs {c1:.6f} (max relative difference {rel:.2e})")
        assert rel < 1e-6, "the peer does not compute the same objective"
        o = cfg["optimizer"]
        t0 = time.perf_counter()
        peer.pi2(o["repetitions"], o["updates"], o["rollouts"], o["noise_variance"], o["temperature"])
        t_peer = time.perf_counter() - t0
    report("PI^2 only, N = 301, 61 rollouts, 1 thread", t_ours_opt, t_peer, "numpy+pinocchio")
    report("whole plan incl. loading and EM, same", t_ours, t_peer, "numpy+pinocchio")


if __name__ == "__main__":
    main()
