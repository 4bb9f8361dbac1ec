//! Semi-implicit Euler: positions advance with the new velocities.

use glam::{DQuat, DVec3};

use crate::aba::aba;
use crate::actuation::explicit_force;
use crate::data::Data;
use crate::kinematics::{fwd_position, fwd_velocity};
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
                q[0] += dt * v[0];
                q[1] += dt * v[1];
                q[2] += dt * v[2];
                let w = DVec3::new(v[3], v[4], v[5]);
                let nq = (quat * rotation_step(w, dt)).normalize();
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

/// The rotation a body-frame angular velocity `w` makes over `dt`: `exp(dt w / 2)`.
#[inline]
pub(crate) fn rotation_step(w: DVec3, dt: f64) -> DQuat {
    let angle = w.length() * dt;
    if angle > 1e-12 {
        DQuat::from_axis_angle(w / w.length(), angle)
    } else {
        DQuat::IDENTITY
    }
}

/// Time derivative of the position coordinates at the current `(qpos, qvel)` => `out`:
/// base `p' = v_lin` (world frame), `quat' = quat * (0, w) / 2`, joints `q' = v`.
fn qpos_rate(model: &Model, data: &Data, out: &mut [f64]) {
    for b in 0..model.nbody() {
        let qa = model.body_qposadr[b];
        let da = model.body_dofadr[b];
        match model.body_joint[b] {
            JointKind::Free => {
                let q = &data.qpos[qa..qa + 7];
                let v = &data.qvel[da..da + 6];
                let quat = DQuat::from_xyzw(q[4], q[5], q[6], q[3]);
                let dq = quat * DQuat::from_xyzw(v[3], v[4], v[5], 0.0);
                out[qa..qa + 7].copy_from_slice(&[
                    v[0],
                    v[1],
                    v[2],
                    0.5 * dq.w,
                    0.5 * dq.x,
                    0.5 * dq.y,
                    0.5 * dq.z,
                ]);
            }
            JointKind::Revolute { .. } => out[qa] = data.qvel[da],
            JointKind::Fixed => {}
        }
    }
}

/// Smooth acceleration at the current state => `qacc` (ABA with explicit forces).
fn smooth_acceleration(model: &Model, data: &mut Data) {
    fwd_position(model, data);
    fwd_velocity(model, data);
    explicit_force(model, data);
    let tau = std::mem::take(&mut data.qfrc_smooth);
    aba(model, data, &tau);
    data.qfrc_smooth = tau;
}

/// One classic RK4 step of the smooth dynamics (no contacts, limits or friction loss).
pub fn rk4_step(model: &Model, data: &mut Data) {
    let dt = model.opt.dt;
    let [mut q0, mut v0, mut dq_sum, mut dv_sum, mut dq] = std::mem::take(&mut data.rk4);
    q0.copy_from_slice(&data.qpos);
    v0.copy_from_slice(&data.qvel);
    dq_sum.iter_mut().for_each(|x| *x = 0.0);
    dv_sum.iter_mut().for_each(|x| *x = 0.0);
    // Stage weights and the step fraction at which the next stage is evaluated.
    for (weight, next) in [(1.0, 0.5), (2.0, 0.5), (2.0, 1.0), (1.0, 0.0)] {
        smooth_acceleration(model, data);
        qpos_rate(model, data, &mut dq);
        for i in 0..model.nq {
            dq_sum[i] += weight * dq[i];
        }
        for i in 0..model.nv {
            dv_sum[i] += weight * data.qacc[i];
        }
        if next > 0.0 {
            for i in 0..model.nq {
                data.qpos[i] = q0[i] + next * dt * dq[i];
            }
            for i in 0..model.nv {
                data.qvel[i] = v0[i] + next * dt * data.qacc[i];
            }
        }
    }
    for i in 0..model.nq {
        data.qpos[i] = q0[i] + dt / 6.0 * dq_sum[i];
    }
    for i in 0..model.nv {
        data.qvel[i] = v0[i] + dt / 6.0 * dv_sum[i];
        data.qacc[i] = dv_sum[i] / 6.0;
    }
    for b in 0..model.nbody() {
        if model.body_joint[b] == JointKind::Free {
            let qa = model.body_qposadr[b];
            let q = &mut data.qpos[qa + 3..qa + 7];
            let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
            q.iter_mut().for_each(|x| *x /= n);
        }
    }
    data.rk4 = [q0, v0, dq_sum, dv_sum, dq];
    data.time += dt;
}
