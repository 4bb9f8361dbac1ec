//! Semi-implicit Euler: positions advance with the new velocities.

use glam::{DQuat, DVec3};

use crate::data::Data;
use crate::model::{JointKind, Model};

/// Integration stage: `qpos += dt * qvel` on the configuration manifold; quaternions are
/// renormalised.
pub fn integrate(model: &Model, data: &mut Data) {
    let dt = model.opt.dt;
    for b in 0..model.nbody() {
        let qa = model.body_qposadr[b];
        let da = model.body_dofadr[b];
        match model.body_joint[b] {
            JointKind::Free => {
                let q = &mut data.qpos[qa..qa + 7];
                let v = &data.qvel[da..da + 6];
                let quat = DQuat::from_xyzw(q[4], q[5], q[6], q[3]);
                let lin = quat * DVec3::new(v[0], v[1], v[2]);
                q[0] += dt * lin.x;
                q[1] += dt * lin.y;
                q[2] += dt * lin.z;
                // Body-frame angular velocity: q <- q * exp(dt w / 2).
                let w = DVec3::new(v[3], v[4], v[5]);
                let angle = w.length() * dt;
                let dq = if angle > 1e-12 { DQuat::from_axis_angle(w / w.length(), angle) } else { DQuat::IDENTITY };
                let nq = (quat * dq).normalize();
                q[3] = nq.w;
                q[4] = nq.x;
                q[5] = nq.y;
                q[6] = nq.z;
            }
            JointKind::Revolute { .. } => data.qpos[qa] += dt * data.qvel[da],
            JointKind::Fixed => {}
        }
    }
}
