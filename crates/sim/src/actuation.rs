//! Actuators and passive joint forces, evaluated at every physics step.
//!
//! Velocity-dependent terms are integrated implicitly: a PD actuator's force at the *next*
//! velocity is `kp (q* - q - dt v') - kd v'`, so its gain `K = kd + dt kp` goes onto the
//! diagonal of the iteration matrix (`qdamp = dt K`) and `kp (q* - q) - K v` into the smooth
//! force. This keeps stiff wheel velocity loops (KYON: kd 60 on a 0.1 kg m^2 wheel) stable at
//! 5 ms, where explicit Euler would diverge. A saturated actuator applies its clamped torque
//! explicitly and contributes no implicit term.
//!
//! An actuator's torque range is its effort limit, narrowed, when the joint has a
//! torque-speed line, to what the motor gives at the step's starting speed
//! ([`crate::model::DofProps::torque_range`]): the line is evaluated explicitly, as Isaac
//! Lab's DC motor model evaluates it at the current joint velocity.

use crate::data::Data;
use crate::model::{Actuator, Model};

/// Actuation stage: `qpos`, `qvel`, `ctrl` => `qfrc_actuator` (explicit estimate), `qdamp`,
/// and the actuator and damping part of `qfrc_smooth` (bias and applied forces are added by
/// the step).
pub fn fwd_actuation(model: &Model, data: &mut Data) {
    let dt = model.opt.dt;
    for d in 0..model.nv {
        let props = &model.dof[d];
        let v = data.qvel[d];
        let u = data.ctrl[d];
        let (lo, hi) = props.torque_range(v);
        data.actuator_range[d] = [lo, hi];
        let inside = |tau: f64| (lo..=hi).contains(&tau);
        // (explicit force, implicit gain K) such that force(v') = explicit - K v'.
        let (explicit, gain) = match data.dof_actuator[d] {
            Actuator::None => (0.0, 0.0),
            Actuator::Position { kp, kd } => {
                let q = data.qpos[model.dof_qposadr(d)];
                let tau = kp * (u - q) - kd * v;
                if inside(tau) {
                    (kp * (u - q), kd + dt * kp)
                } else {
                    (tau.clamp(lo, hi), 0.0)
                }
            }
            Actuator::Velocity { kd } => {
                let tau = kd * (u - v);
                if inside(tau) {
                    (kd * u, kd)
                } else {
                    (tau.clamp(lo, hi), 0.0)
                }
            }
            Actuator::Torque => (u.clamp(lo, hi), 0.0),
        };
        let k = gain + props.damping;
        data.qdamp[d] = dt * k;
        data.qfrc_actuator[d] = explicit - gain * v;
        data.qfrc_smooth[d] = explicit - k * v;
        // Coulomb friction of a joint sliding fast enough that one step's friction cannot
        // stop it is a constant force against the motion; only slower joints need a
        // constraint row (stiction).
        data.dof_sliding[d] = props.frictionloss > 0.0 && v.abs() > FRICTION_SLIDE_SPEED;
        if data.dof_sliding[d] {
            data.qfrc_smooth[d] -= props.frictionloss * v.signum();
        }
    }
}

/// Joint speed (rad/s) above which friction loss is applied as a force instead of a
/// constraint. One step of friction changes a joint's speed by `f dt / I`: 0.09 rad/s on
/// Go2-W, 0.10 on KYON, well below this, so a sliding joint cannot be reversed by it.
pub const FRICTION_SLIDE_SPEED: f64 = 0.5;

/// After the step's new velocity `qvel` is known: the torque each actuator really applied,
/// `explicit - K v'`, clamped to the step's torque range (the readout used by rewards).
pub fn actuator_readout(model: &Model, data: &mut Data) {
    let dt = model.opt.dt;
    for d in 0..model.nv {
        let [lo, hi] = data.actuator_range[d];
        let v = data.qvel[d];
        let u = data.ctrl[d];
        data.qfrc_actuator[d] = match data.dof_actuator[d] {
            Actuator::None => 0.0,
            Actuator::Position { kp, kd } => {
                let q = data.qpos[model.dof_qposadr(d)];
                let tau = kp * (u - q) - (kd + dt * kp) * v;
                tau.clamp(lo, hi)
            }
            Actuator::Velocity { kd } => (kd * (u - v)).clamp(lo, hi),
            Actuator::Torque => u.clamp(lo, hi),
        };
    }
}

/// Explicit generalised force of actuators, damping and applied forces at the current state
/// (no implicit split) => `qfrc_smooth` (used by the RK4 integrator).
pub fn explicit_force(model: &Model, data: &mut Data) {
    for d in 0..model.nv {
        let props = &model.dof[d];
        let v = data.qvel[d];
        let u = data.ctrl[d];
        let (lo, hi) = props.torque_range(v);
        let tau = match data.dof_actuator[d] {
            Actuator::None => 0.0,
            Actuator::Position { kp, kd } => kp * (u - data.qpos[model.dof_qposadr(d)]) - kd * v,
            Actuator::Velocity { kd } => kd * (u - v),
            Actuator::Torque => u,
        };
        data.qfrc_actuator[d] = tau.clamp(lo, hi);
        data.qfrc_smooth[d] = data.qfrc_actuator[d] - props.damping * v + data.qfrc_applied[d];
    }
}
