//! Per-environment state and every intermediate the pipeline computes, sized once from a
//! [`Model`] so that stepping never allocates.

use glam::{DMat3, DVec3};

use crate::model::Model;
use crate::spatial::{ArticulatedInertia, Force, Motion, RigidInertia, Transform};

/// Most contacts kept per step; deeper ones win when there are more candidates.
pub const MAX_CONTACTS: usize = 32;

/// One point contact between a geom and the ground.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Contact {
    /// Body in contact.
    pub body: usize,
    /// Geom in contact.
    pub geom: usize,
    /// Which point of the geom (corner, rim point, ...), for warm starting.
    pub feature: usize,
    /// Contact point on the ground surface, world frame.
    pub point: DVec3,
    /// Ground normal (pointing out of the ground), world frame.
    pub normal: DVec3,
    /// First tangent direction.
    pub t1: DVec3,
    /// Second tangent direction.
    pub t2: DVec3,
    /// Signed distance between the geom and the ground (negative: penetration), m.
    pub gap: f64,
    /// Coulomb friction coefficient.
    pub friction: f64,
    /// Impulse on the body over the step `(normal, t1, t2)`, N s.
    pub impulse: [f64; 3],
    /// How much the gap changes over the step along the integrator's true (curved) path at
    /// the unconstrained velocity, m; `None` where not predicted (ground vertices). The
    /// solver takes the part its linear model `dt J v` misses as a correction.
    pub advance: Option<f64>,
    /// Found by a second collision pass ([`crate::collision::collide_again`]): `advance` is
    /// along the first solve's velocity (`Data::qvel_pred`) instead of `qvel_free`.
    pub second_pass: bool,
}

/// Everything that changes as an environment runs. Create with [`Data::new`].
#[derive(Clone, Debug)]
pub struct Data {
    /// Simulated time (s).
    pub time: f64,
    /// Position coordinates, `[nq]`.
    pub qpos: Vec<f64>,
    /// Velocities, `[nv]`.
    pub qvel: Vec<f64>,
    /// Accelerations of the last step or of the last `aba`, `[nv]`.
    pub qacc: Vec<f64>,
    /// Actuator inputs per dof (position or velocity target, or torque), `[nv]`.
    pub ctrl: Vec<f64>,
    /// External generalised forces, `[nv]`.
    pub qfrc_applied: Vec<f64>,
    /// Actuator torques applied during the last step (the readout), `[nv]`.
    pub qfrc_actuator: Vec<f64>,
    /// Bias forces `C(q, v) + g(q)` from `rnea` with zero acceleration, `[nv]`.
    pub qfrc_bias: Vec<f64>,
    /// Output of `rnea`, `[nv]`.
    pub qfrc_inverse: Vec<f64>,
    /// Smooth generalised force of the step (actuators, damping, applied, minus bias), `[nv]`.
    pub qfrc_smooth: Vec<f64>,
    /// Generalised constraint forces of the last step (contacts, limits, friction loss), `[nv]`.
    pub qfrc_constraint: Vec<f64>,

    /// Body inertias this environment simulates (the model's, unless randomised), `[nbody]`.
    pub body_inertia: Vec<RigidInertia>,
    /// Actuators this environment simulates (the model's, unless randomised), `[nv]`.
    pub dof_actuator: Vec<crate::model::Actuator>,
    /// Coulomb friction coefficient between this robot and the ground.
    pub friction: f64,

    /// Transform from the parent frame to each body frame, `[nbody]`.
    pub x_parent: Vec<Transform>,
    /// Body orientation in the world (columns: body axes), `[nbody]`.
    pub xrot: Vec<DMat3>,
    /// Body origin in the world, `[nbody]`.
    pub xpos: Vec<DVec3>,
    /// Sine and cosine of each revolute body's joint angle, from
    /// [`crate::kinematics::fwd_position`], `[nbody]`.
    pub joint_sincos: Vec<(f64, f64)>,
    /// Body orientation after the step at the predicted velocity `qvel_pred`, `[nbody]`.
    pub xrot_next: Vec<DMat3>,
    /// Body origin after the step at `qvel_pred`, `[nbody]`.
    pub xpos_next: Vec<DVec3>,
    /// Spatial velocity of each body, body frame, `[nbody]`.
    pub cvel: Vec<Motion>,
    /// Spatial velocity of each body in the common frame (RNEA), `[nbody]`.
    pub cvel_w: Vec<Motion>,
    /// How the first solve changed each body's velocity from the free step, common frame
    /// (second contact pass), `[nbody]`.
    pub body_dvel: Vec<Motion>,
    /// Which geoms the first solve moved by the contact margin or more against the free
    /// step: the ones a second contact pass looks at again, `[ngeom]`.
    pub geom_moved: Vec<bool>,
    /// Collision scratch: how many of the contacts being collected belong to each geom
    /// (a full list keeps every geom's most urgent one), `[ngeom]`.
    pub geom_contacts: Vec<u16>,
    /// Spatial acceleration scratch: common frame in the RNEA, body frame in the ABA,
    /// `[nbody]`.
    pub cacc: Vec<Motion>,
    /// Spatial force scratch: common frame in the RNEA, body frame in the ABA, `[nbody]`.
    pub cfrc: Vec<Force>,
    /// Each body's own inertia in the common frame (world axes about the root body's origin,
    /// see [`crate::crba::common_frame`]), `[nbody]`.
    pub cinert: Vec<RigidInertia>,
    /// Composite rigid-body inertias (CRBA), common frame, `[nbody]`.
    pub crb: Vec<RigidInertia>,
    /// Each dof's motion subspace in the CRBA's frame (world axes, root body origin), `[nv]`.
    pub dof_motion_w: Vec<Motion>,
    /// Articulated-body inertias (ABA), body frame, `[nbody]`.
    pub ia: Vec<ArticulatedInertia>,
    /// `U = I^A S` per dof (ABA), `[nv]`.
    pub aba_u: Vec<Force>,
    /// `D^-1` per dof (ABA), `[nv]`.
    pub aba_dinv: Vec<f64>,
    /// `u = tau - S^T p^A` per dof (ABA), `[nv]`.
    pub aba_uu: Vec<f64>,
    /// Joint-space inertia (CRBA, with armature), lower triangle by sparse rows: row `i`
    /// holds `(i, j)` for `j` in [`Model::dof_path`]`(i)` (the diagonal first), at
    /// `Model::dof_path_adr[i]`, `[nnz]`.
    pub qm: Vec<f64>,
    /// `L^T D L` factor of the step's iteration matrix, the layout of `qm`: `D` where the
    /// diagonal is, unit-lower `L` off it.
    pub qld: Vec<f64>,
    /// Diagonal added to `qm` for implicit damping and PD stiffness, `[nv]`.
    pub qdamp: Vec<f64>,
    /// Unconstrained next velocity, `[nv]`.
    pub qvel_free: Vec<f64>,
    /// The velocity the predicted poses (`xrot_next`, `xpos_next`) step with: `qvel_free`,
    /// or on a second contact pass the first pass's constrained velocity, `[nv]`.
    pub qvel_pred: Vec<f64>,

    /// Motion subspace column of each dof in its body frame (`S`), `[nv]`.
    pub cdof: Vec<Motion>,
    /// World-frame angular axis of each dof's motion (zero for base translation), `[nv]`.
    pub dof_axis: Vec<DVec3>,
    /// World-frame linear direction of each dof's motion at its body origin, `[nv]`.
    pub dof_lin: Vec<DVec3>,

    /// Active contacts of the last step.
    pub contacts: Vec<Contact>,
    /// Contacts of the step before, for warm starting.
    pub contacts_prev: Vec<Contact>,
    /// Contact force on each body from the ground, world frame (N), `[nbody]`.
    pub body_contact_force: Vec<DVec3>,
    /// Constraint rows scratch: Jacobians `[rows * nv]`.
    pub efc_j: Vec<f64>,
    /// Constraint rows scratch: `Z = D^-1/2 L^-T J^T` by rows `[rows * nv]` (with
    /// `M = L^T D L`, the Delassus matrix is `J M^-1 J^T = Z Z^T`); zero off each row's chain.
    pub efc_z: Vec<f64>,
    /// Constraint rows scratch: `W = M^-1 J^T` by rows `[rows * nv]` (velocity-space sweeps).
    pub efc_w: Vec<f64>,
    /// `D^-1/2 Z` transposed (velocity-space sweeps), dof-major with the row count rounded
    /// up to whole registers as stride `[nv * (rows + LANES)]`.
    pub efc_zt: Vec<f64>,
    /// Constraint rows scratch: the deepest dof each row's Jacobian reaches; the row is
    /// non-zero only on that dof's path to the root `[rows]`.
    pub efc_leaf: Vec<usize>,
    /// Constraint rows scratch: the Delassus matrix `J M^-1 J^T`, `[n * n]` for this step's
    /// `n` rows (grown on first need, then reused).
    pub efc_a: Vec<f64>,
    /// Constraint rows scratch: each row's velocity `J_r v` at the current impulses `[rows]`.
    pub efc_u: Vec<f64>,
    /// `1 / sqrt(D)` of the factor `qld`, `[nv]`.
    pub qld_isqrt: Vec<f64>,
    /// Constraint rows scratch: diagonal of `J M^-1 J^T` `[rows]`.
    pub efc_diag: Vec<f64>,
    /// Constraint rows scratch: impulses `[rows]`.
    pub efc_lambda: Vec<f64>,
    /// Constraint rows scratch: velocity targets `[rows]`.
    pub efc_target: Vec<f64>,
    /// Constraint rows scratch: impulse bounds `[rows]` (scalar rows).
    pub efc_lo: Vec<f64>,
    /// Constraint rows scratch: `(dof, sign)` of joint rows (`J = sign e_dof`) `[rows]`.
    pub efc_dof: Vec<(usize, f64)>,
    /// Constraint rows scratch: impulse bounds `[rows]` (scalar rows).
    pub efc_hi: Vec<f64>,
    /// Largest eigenvalue of each contact's 2x2 friction block of `J M^-1 J^T`
    /// `[MAX_CONTACTS]`.
    pub efc_t12: Vec<f64>,
    /// Per contact: `1 / t12`, and the couplings `J_t1 W_n`, `J_t2 W_n` that carry the
    /// normal update into the friction velocities `[MAX_CONTACTS]`.
    pub efc_fric: Vec<[f64; 3]>,
    /// Constraint rows scratch: `1 / diag` `[rows]`.
    pub efc_inv_diag: Vec<f64>,
    /// Constraint rows scratch: one path's solve, up to three rows at once, by path entry
    /// `[nv]`.
    pub efc_path_u: Vec<[f64; 3]>,
    /// Constraint rows scratch: where each path entry's row of `qld` starts, less its place
    /// on the path `[nv]`.
    pub efc_path_row: Vec<usize>,
    /// Whether each dof's friction loss was applied as a sliding force this step, `[nv]`.
    pub dof_sliding: Vec<bool>,
    /// Each actuator's torque range `[lo, hi]` this step (the effort limit, narrowed by the
    /// torque-speed line at the step's starting speed), `[nv]`.
    pub actuator_range: Vec<[f64; 2]>,
    /// Each dof's lower-limit, upper-limit and friction-loss impulses of the last step, for
    /// warm starting its rows, `[nv]`.
    pub dof_impulse: Vec<[f64; 3]>,
    /// Constraint rows scratch: which of its dof's impulses a joint row is (0 lower limit,
    /// 1 upper limit, 2 friction loss) `[rows]`.
    pub efc_slot: Vec<u8>,
    /// Which limit rows of each dof are active (bit 0 lower, bit 1 upper), `[nv]`.
    pub limit_rows: Vec<u8>,
    /// Sweeps the solver used in the last step.
    pub solver_iterations: usize,
    /// Constraint rows of the last step (contacts count three).
    pub solver_rows: usize,
    /// Largest constraint-velocity change in the last sweep (m/s or rad/s).
    pub solver_residual: f64,
    /// Scratch vector `[nv]`.
    pub scratch: Vec<f64>,
    /// RK4 scratch: start of step positions `[nq]`, velocities `[nv]`, position-rate and
    /// acceleration accumulators `[nq]`, `[nv]`, and one stage's position rate `[nq]`.
    pub rk4: [Vec<f64>; 5],
}

/// Most constraint rows: three per contact, three per dof (two limits, friction loss).
pub fn max_rows(model: &Model) -> usize {
    3 * MAX_CONTACTS + 3 * model.nv
}

impl Data {
    /// State at the model's reference configuration, at rest.
    pub fn new(model: &Model) -> Data {
        let nb = model.nbody();
        let nv = model.nv;
        let rows = max_rows(model);
        Data {
            time: 0.0,
            qpos: model.qpos0(),
            qvel: vec![0.0; nv],
            qacc: vec![0.0; nv],
            ctrl: vec![0.0; nv],
            qfrc_applied: vec![0.0; nv],
            qfrc_actuator: vec![0.0; nv],
            qfrc_bias: vec![0.0; nv],
            qfrc_inverse: vec![0.0; nv],
            qfrc_smooth: vec![0.0; nv],
            qfrc_constraint: vec![0.0; nv],
            body_inertia: model.body_inertia.clone(),
            dof_actuator: model.dof_actuator.clone(),
            friction: model.opt.friction,
            x_parent: vec![Transform::IDENTITY; nb],
            xrot: vec![DMat3::IDENTITY; nb],
            xpos: vec![DVec3::ZERO; nb],
            joint_sincos: vec![(0.0, 1.0); nb],
            xrot_next: vec![DMat3::IDENTITY; nb],
            xpos_next: vec![DVec3::ZERO; nb],
            cvel: vec![Motion::ZERO; nb],
            cvel_w: vec![Motion::ZERO; nb],
            body_dvel: vec![Motion::ZERO; nb],
            geom_moved: vec![false; model.geoms.len()],
            geom_contacts: vec![0; model.geoms.len()],
            cacc: vec![Motion::ZERO; nb],
            cfrc: vec![Force::ZERO; nb],
            cinert: vec![RigidInertia::default(); nb],
            crb: vec![RigidInertia::default(); nb],
            ia: vec![ArticulatedInertia::default(); nb],
            aba_u: vec![Force::ZERO; nv],
            aba_dinv: vec![0.0; nv],
            aba_uu: vec![0.0; nv],
            qm: vec![0.0; model.nnz_m()],
            qld: vec![0.0; model.nnz_m()],
            qdamp: vec![0.0; nv],
            qvel_free: vec![0.0; nv],
            qvel_pred: vec![0.0; nv],
            cdof: model.dof_motion.clone(),
            dof_motion_w: vec![Motion::ZERO; nv],
            dof_axis: vec![DVec3::ZERO; nv],
            dof_lin: vec![DVec3::ZERO; nv],
            contacts: Vec::with_capacity(MAX_CONTACTS),
            contacts_prev: Vec::with_capacity(MAX_CONTACTS),
            body_contact_force: vec![DVec3::ZERO; nb],
            efc_j: vec![0.0; rows * nv],
            efc_z: vec![0.0; rows * nv],
            efc_w: vec![0.0; rows * nv],
            efc_zt: vec![0.0; (rows + crate::constraint::LANES) * nv],
            efc_leaf: vec![0; rows],
            // The automatic solver space builds A for at most nv rows; limits joining after
            // the sweeps, or a forced constraint space, can grow it (rarely, and only to a
            // size not seen before).
            efc_a: vec![0.0; rows.min(nv) * rows.min(nv)],
            efc_u: vec![0.0; rows],
            qld_isqrt: vec![0.0; nv],
            efc_diag: vec![0.0; rows],
            efc_lambda: vec![0.0; rows],
            efc_target: vec![0.0; rows],
            efc_lo: vec![0.0; rows],
            efc_dof: vec![(0, 0.0); rows],
            efc_hi: vec![0.0; rows],
            efc_t12: vec![0.0; MAX_CONTACTS],
            efc_path_u: vec![[0.0; 3]; nv],
            efc_path_row: vec![0; nv],
            efc_fric: vec![[0.0; 3]; MAX_CONTACTS],
            efc_inv_diag: vec![0.0; rows],
            limit_rows: vec![0; nv],
            dof_sliding: vec![false; nv],
            actuator_range: vec![[0.0; 2]; nv],
            dof_impulse: vec![[0.0; 3]; nv],
            efc_slot: vec![0; rows],
            solver_iterations: 0,
            solver_rows: 0,
            solver_residual: 0.0,
            scratch: vec![0.0; nv],
            rk4: [
                vec![0.0; model.nq],
                vec![0.0; nv],
                vec![0.0; model.nq],
                vec![0.0; nv],
                vec![0.0; model.nq],
            ],
        }
    }

    /// Forgets what the next solve would warm-start from (the last contacts and the joint
    /// rows' impulses): for a state set from outside, which they do not belong to.
    pub fn clear_warm_start(&mut self) {
        self.contacts.clear();
        self.contacts_prev.clear();
        self.dof_impulse.iter_mut().for_each(|i| *i = [0.0; 3]);
    }

    /// Whether every position and velocity is finite.
    pub fn is_finite(&self) -> bool {
        self.qpos
            .iter()
            .chain(self.qvel.iter())
            .all(|x| x.is_finite())
    }
}
