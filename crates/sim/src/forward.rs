//! One physics step, sequencing the stages (MuJoCo's `mj_step` shape):
//! position => velocity => actuation => smooth acceleration => collision => constraint =>
//! integration.

use crate::actuation::{actuator_readout, fwd_actuation};
use crate::collision::{collide, collide_again, mark_moved_geoms, Ground};
use crate::constraint::fwd_constraint;
use crate::data::Data;
use crate::integrate::{integrate, rk4_step};
use crate::kinematics::{fwd_position, fwd_velocity, predict_poses};
use crate::model::{Integrator, Model};
use crate::{crba, rnea};

/// Advances `data` by `model.opt.dt` on `ground`.
pub fn step<G: Ground + ?Sized>(model: &Model, data: &mut Data, ground: &G) {
    if model.opt.integrator == Integrator::Rk4 {
        rk4_step(model, data);
        return;
    }
    fwd_position(model, data);
    fwd_velocity(model, data);
    fwd_actuation(model, data);
    fwd_smooth(model, data);
    data.qvel_pred.copy_from_slice(&data.qvel_free);
    predict_poses(model, data);
    collide(model, data, ground);
    fwd_constraint(model, data);
    let dt = model.opt.dt;
    if model.opt.second_contact_pass && !ground.is_planar() && mark_moved_geoms(model, data) {
        // The first pass's impulses warm-start the second (`collide_again` keeps them as
        // the previous contacts).
        data.qvel_pred.copy_from_slice(&data.qvel);
        predict_poses(model, data);
        if collide_again(model, data, ground) > 0 {
            fwd_constraint(model, data);
        }
    }
    // Smooth acceleration plus the constraint's velocity change (zipped, so that the
    // divisions go a register at a time).
    for ((a, v), v_free) in data.qacc.iter_mut().zip(&data.qvel).zip(&data.qvel_free) {
        *a += (v - v_free) / dt;
    }
    actuator_readout(model, data);
    integrate(model, data);
    data.time += dt;
}

/// Smooth stage: `qm`, its factor with the implicit diagonal, `qfrc_bias`, `qfrc_smooth`,
/// the unconstrained acceleration `qacc` and next velocity `qvel_free`.
pub fn fwd_smooth(model: &Model, data: &mut Data) {
    crba::common_frame(model, data);
    crba::composite(model, data);
    crba::factor(model, data);
    rnea::bias_after_common_frame(model, data);
    let dt = model.opt.dt;
    for d in 0..model.nv {
        data.qacc[d] = data.qfrc_smooth[d] + data.qfrc_applied[d] - data.qfrc_bias[d];
    }
    crba::solve(model, &data.qld, &mut data.qacc);
    for d in 0..model.nv {
        data.qvel_free[d] = data.qvel[d] + dt * data.qacc[d];
    }
}

/// Steps `data` `n` times.
pub fn step_n<G: Ground + ?Sized>(model: &Model, data: &mut Data, ground: &G, n: usize) {
    for _ in 0..n {
        step(model, data, ground);
    }
}
