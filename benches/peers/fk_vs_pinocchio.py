"""FK + Jacobian of the iCub 10-joint chain (root_link -> r_hand): taskseq against Pinocchio.

taskseq is called batched (`fk_batch` + `jacobian_batch` over 1000 configurations: one Python call
each, the loop in Rust); Pinocchio per configuration (`forwardKinematics` + `updateFramePlacement`
+ `computeFrameJacobian`), which includes Python's per-call overhead of three calls. The
Rust-level comparison without Python is the criterion bench `kinematics/icub10_fk_jacobian`.

    python benches/peers/fk_vs_pinocchio.py
"""

import numpy as np
import pinocchio as pin

import taskseq
from common import ICUB, median_time, report


def main():
    robot = taskseq.Robot.from_urdf(ICUB / "model.urdf", "root_link", "r_hand")
    model = pin.buildModelFromUrdf(str(ICUB / "model.urdf"))
    data = model.createData()
    fid = model.getFrameId("r_hand")
    qidx = [model.joints[model.getJointId(n)].idx_q for n in robot.joint_names]
    rng = np.random.default_rng(0)
    Q = rng.uniform(robot.lower, robot.upper, (1000, robot.dof))
    Qfull = np.zeros((1000, model.nq))
    Qfull[:, qidx] = Q

    def ours():
        robot.fk_batch(Q)
        robot.jacobian_batch(Q)

    def peer():
        for q in Qfull:
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacement(model, data, fid)
            pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)

    def ours_single():
        for q in Q:
            robot.fk(q)
            robot.jacobian(q)

    def ours_fk():
        for q in Q:
            robot.fk(q)

    def ours_jacobian():
        for q in Q:
            robot.jacobian(q)

    def peer_fk():
        for q in Qfull:
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacement(model, data, fid)

    def peer_jacobian():
        for q in Qfull:
            pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)

    t_ours = median_time(ours) / 1000
    report("FK + J, per configuration (batched ours)", t_ours, median_time(peer) / 1000, "pinocchio")
    report("FK + J, per configuration (both per call)", median_time(ours_single) / 1000, median_time(peer) / 1000, "pinocchio")
    # One call each from Python: taskseq's fk / jacobian against Pinocchio's forwardKinematics +
    # updateFramePlacement / computeFrameJacobian (float64 arrays; lists take a slower path).
    report("FK, one call", median_time(ours_fk) / 1000, median_time(peer_fk) / 1000, "pinocchio")
    report("Jacobian, one call", median_time(ours_jacobian) / 1000, median_time(peer_jacobian) / 1000, "pinocchio")


if __name__ == "__main__":
    main()
