//! The read-only description of a robot: a tree of rigid bodies, their joints, actuators and
//! collision geometry. Built once (by hand or by `uprise-robot` from a URDF), shared by every
//! environment; all per-environment state lives in [`crate::Data`].
//!
//! Bodies are stored parent-before-child (`body_parent[b] < b`), so forward passes run in index
//! order and backward passes in reverse, as in MuJoCo and Pinocchio.

use glam::{DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use crate::spatial::{Motion, RigidInertia};

/// Parent index of a body attached to the world.
pub const WORLD: usize = usize::MAX;

/// How a body is connected to its parent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointKind {
    /// Six degrees of freedom to the world: `q = (x, y, z, qw, qx, qy, qz)`,
    /// `v = (linear velocity of the body origin in the world frame, angular velocity in the
    /// body frame)`: MuJoCo's convention. A world-frame linear velocity does not rotate with
    /// the body, so a fast-spinning body's translation integrates without the growth explicit
    /// Euler gives a body-frame one.
    Free,
    /// One rotation about `axis` (unit, body frame, through the body origin).
    Revolute {
        /// Rotation axis in the body (= joint) frame.
        axis: DVec3,
    },
    /// Welded to the parent (only for a root attached to the world; other fixed joints are
    /// merged into their parent when the model is built).
    Fixed,
}

impl JointKind {
    /// Number of position coordinates.
    pub fn nq(&self) -> usize {
        match self {
            JointKind::Free => 7,
            JointKind::Revolute { .. } => 1,
            JointKind::Fixed => 0,
        }
    }

    /// Number of velocity coordinates (degrees of freedom).
    pub fn nv(&self) -> usize {
        match self {
            JointKind::Free => 6,
            JointKind::Revolute { .. } => 1,
            JointKind::Fixed => 0,
        }
    }
}

/// The actuator on one degree of freedom, evaluated at every physics step.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub enum Actuator {
    /// No actuator: the control input is ignored.
    #[default]
    None,
    /// `tau = kp (q* - q) - kd qd`, clamped to the effort limit; `ctrl` is `q*`.
    Position {
        /// Stiffness (N m / rad).
        kp: f64,
        /// Damping (N m s / rad).
        kd: f64,
    },
    /// `tau = kd (qd* - qd)`, clamped to the effort limit; `ctrl` is `qd*`.
    Velocity {
        /// Gain (N m s / rad).
        kd: f64,
    },
    /// `tau = ctrl`, clamped to the effort limit.
    Torque,
}

/// A collision primitive, sizes in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Sphere of `radius`.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// Box with half extents along the geom's x, y, z.
    Box {
        /// Half extents.
        half: DVec3,
    },
    /// Cylinder along the geom's z axis.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Half of the length.
        half_length: f64,
    },
    /// Capsule (segment swept by a sphere) along the geom's z axis.
    Capsule {
        /// Radius.
        radius: f64,
        /// Half of the segment length (caps excluded).
        half_length: f64,
    },
}

impl Shape {
    /// Lowest world z of the shape placed at `center` with orientation `rot` (columns: the
    /// shape's axes in the world).
    pub fn lowest_z(&self, rot: DMat3, center: DVec3) -> f64 {
        let az = rot.z_axis.z;
        match *self {
            Shape::Sphere { radius } => center.z - radius,
            Shape::Box { half } => {
                center.z
                    - rot.x_axis.z.abs() * half.x
                    - rot.y_axis.z.abs() * half.y
                    - az.abs() * half.z
            }
            Shape::Cylinder {
                radius,
                half_length,
            } => center.z - az.abs() * half_length - radius * (1.0 - az * az).max(0.0).sqrt(),
            Shape::Capsule {
                radius,
                half_length,
            } => center.z - az.abs() * half_length - radius,
        }
    }

    /// Radius of a sphere about the geom origin that contains the shape.
    pub fn bounding_radius(&self) -> f64 {
        match *self {
            Shape::Sphere { radius } => radius,
            Shape::Box { half } => half.length(),
            Shape::Cylinder {
                radius,
                half_length,
            } => (radius * radius + half_length * half_length).sqrt(),
            Shape::Capsule {
                radius,
                half_length,
            } => radius + half_length,
        }
    }
}

/// A collision geom fixed to a body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Geom {
    /// Body the geom is attached to.
    pub body: usize,
    /// Shape and size.
    pub shape: Shape,
    /// Position in the body frame.
    pub pos: DVec3,
    /// Orientation in the body frame (columns: the geom's axes).
    pub rot: DMat3,
}

/// Per-degree-of-freedom joint properties.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DofProps {
    /// Rotor inertia added to the mass-matrix diagonal (kg m^2).
    pub armature: f64,
    /// Viscous damping (N m s / rad), treated implicitly.
    pub damping: f64,
    /// Coulomb friction loss (N m), a velocity constraint.
    pub frictionloss: f64,
    /// Position limits `(lower, upper)` when limited.
    pub range: Option<(f64, f64)>,
    /// Effort limit (N m); actuator torques are clamped to it.
    pub effort: f64,
    /// Velocity limit (rad/s). Enforced only through the torque-speed line below; without
    /// one it is reported, not enforced.
    pub velocity: f64,
    /// Stall torque of the motor's torque-speed line (N m; Isaac Lab's DC motor
    /// `saturation_effort`): the actuator's torque is kept within
    /// `[sat (-1 - v / velocity), sat (1 - v / velocity)]` as well as within the effort
    /// limit, so it falls to zero at the velocity limit when turning the way it pushes.
    /// Infinite: no torque-speed line (the torque range is the effort limit at any speed).
    pub saturation: f64,
}

impl DofProps {
    /// The torque range `(lo, hi)` an actuator has at joint speed `v`: the effort limit,
    /// narrowed by the torque-speed line when there is one.
    #[inline]
    pub fn torque_range(&self, v: f64) -> (f64, f64) {
        let e = self.effort;
        if self.saturation.is_finite() && self.velocity.is_finite() {
            let s = v / self.velocity;
            let hi = (self.saturation * (1.0 - s)).clamp(0.0, e);
            let lo = (self.saturation * (-1.0 - s)).clamp(-e, 0.0);
            (lo, hi)
        } else {
            (-e, e)
        }
    }
}

impl Default for DofProps {
    fn default() -> Self {
        DofProps {
            armature: 0.0,
            damping: 0.0,
            frictionloss: 0.0,
            range: None,
            effort: f64::INFINITY,
            velocity: f64::INFINITY,
            saturation: f64::INFINITY,
        }
    }
}

/// Time integrator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// Semi-implicit Euler with implicit joint damping and PD gains, contacts and limits
    /// (the simulator's integrator).
    #[default]
    Euler,
    /// Classic fourth-order Runge-Kutta on the smooth dynamics only (no contacts, limits or
    /// friction loss): for validating the dynamics against analytic results.
    Rk4,
}

/// Where the constraint solver's sweeps keep the rows' velocities (the same iterates either
/// way, up to rounding; the cost differs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SolverSpace {
    /// Constraint space while there are at most `nv` rows, velocity space beyond.
    #[default]
    Auto,
    /// Row velocities `J v`, through the Delassus matrix `J M^-1 J^T` (a row update costs
    /// the row count).
    Constraint,
    /// The generalized velocity, through `M^-1 J^T` (a row update costs `nv`).
    Velocity,
}

/// Numerical settings of the simulator; defaults are the paper's (5 ms physics step).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Options {
    /// Physics time step (s).
    pub dt: f64,
    /// Time integrator.
    pub integrator: Integrator,
    /// Gravity in the world frame (m/s^2).
    pub gravity: [f64; 3],
    /// Maximum projected Gauss-Seidel sweeps per step. Warm starting carries the impulses
    /// across steps, so a few sweeps suffice for simulation at control rates (PhysX-based
    /// RL simulators run 4 to 8); tests check resting, sliding and limits at this value.
    pub solver_iterations: usize,
    /// Sweeps stop once no row's update changes its constraint velocity by more than this
    /// (m/s or rad/s).
    pub solver_tolerance: f64,
    /// Fraction of a penetration (beyond `contact_slop`) corrected per step.
    pub contact_erp: f64,
    /// Penetration tolerated without correction (m), so resting contacts do not jitter.
    pub contact_slop: f64,
    /// Contacts are created when the gap is below this (m), or below what the point's
    /// approach speed closes in two steps (speculative contacts stop fast bodies at the
    /// surface instead of inside it).
    pub contact_margin: f64,
    /// Relative regularisation added to each constraint's diagonal (keeps redundant contacts
    /// well posed; small enough that static friction does not creep).
    pub regularization: f64,
    /// Default Coulomb friction coefficient between bodies and the ground.
    pub friction: f64,
    /// Where the solver's sweeps run.
    pub solver_space: SolverSpace,
    /// On a ground that is not one plane, collide and solve a second time when the first
    /// solve changed the motion: the contacts are then found, and their paths' curvature
    /// measured, along the constrained step instead of the unconstrained one (an impact
    /// elsewhere can swing a link into a stair's edge that the free motion would miss).
    pub second_contact_pass: bool,
    /// Leave out of the solve the speculative contacts (gap at least `contact_margin`) that
    /// the free step would not close, and add those the solved velocity would close before
    /// solving again: the same solution with fewer rows (docs/physics.md).
    pub defer_speculative_contacts: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            dt: 0.005,
            integrator: Integrator::Euler,
            gravity: [0.0, 0.0, -9.81],
            solver_iterations: 12,
            solver_tolerance: 1e-5,
            contact_erp: 0.2,
            contact_slop: 0.0005,
            contact_margin: 0.001,
            regularization: 1e-8,
            friction: 1.0,
            solver_space: SolverSpace::Auto,
            second_contact_pass: true,
            defer_speculative_contacts: true,
        }
    }
}

/// Description of one body before the model is assembled.
#[derive(Clone, Debug)]
pub struct BodySpec {
    /// Name (URDF link name).
    pub name: String,
    /// Parent body index, or [`WORLD`].
    pub parent: usize,
    /// Joint to the parent.
    pub joint: JointKind,
    /// Joint name (URDF joint name; the body name for the root).
    pub joint_name: String,
    /// Position of the joint frame in the parent body frame.
    pub pos: DVec3,
    /// Orientation of the joint frame in the parent body frame.
    pub rot: DMat3,
    /// Inertia in the body frame.
    pub inertia: RigidInertia,
    /// Joint properties (for a one-dof joint).
    pub dof: DofProps,
}

/// The assembled, read-only model. Field names follow MuJoCo's `object_property` style.
#[derive(Clone, Debug)]
pub struct Model {
    /// Number of position coordinates.
    pub nq: usize,
    /// Number of degrees of freedom.
    pub nv: usize,
    /// Body names, `[nbody]`.
    pub body_name: Vec<String>,
    /// Parent of each body (`WORLD` for a root), `[nbody]`, `body_parent[b] < b`.
    pub body_parent: Vec<usize>,
    /// Joint connecting each body to its parent, `[nbody]`.
    pub body_joint: Vec<JointKind>,
    /// Joint names, `[nbody]`.
    pub joint_name: Vec<String>,
    /// Joint frame position in the parent frame, `[nbody]`.
    pub body_pos: Vec<DVec3>,
    /// Joint frame orientation in the parent frame, `[nbody]`.
    pub body_rot: Vec<DMat3>,
    /// Spatial inertia in the body frame, `[nbody]`.
    pub body_inertia: Vec<RigidInertia>,
    /// First position coordinate of each body's joint, `[nbody]`.
    pub body_qposadr: Vec<usize>,
    /// First degree of freedom of each body's joint, `[nbody]`.
    pub body_dofadr: Vec<usize>,
    /// Body moved by each dof, `[nv]`.
    pub dof_body: Vec<usize>,
    /// Previous dof on the path to the root (`usize::MAX` at the root): the sparsity of the
    /// mass matrix (Featherstone's lambda), `[nv]`.
    pub dof_parent: Vec<usize>,
    /// Each dof's path to the root, itself first, packed (see [`Model::dof_path`]): the
    /// columns of its row in the sparse `qm` and `qld`, so the factor and solves walk
    /// contiguous memory instead of chasing `dof_parent`, `[nnz]`.
    pub dof_path_list: Vec<usize>,
    /// Start of each dof's path in `dof_path_list`, and of its row in `qm` and `qld`,
    /// `[nv + 1]`.
    pub dof_path_adr: Vec<usize>,
    /// Entries of each dof's path before the free base's six dofs, which end every path of a
    /// floating tree as `[5, 4, 3, 2, 1, 0]` (the whole path where it does not end so): the
    /// factor and solves handle that fixed tail with fixed-size code, `[nv]`.
    pub dof_path_branch: Vec<usize>,
    /// `nv x nv`: for dofs `a` and `b`, one past the last dof on both paths to the root (0 if
    /// none). Two rows whose Jacobians live on those paths overlap only below it.
    pub dof_meet: Vec<usize>,
    /// Last dof on the path from each body to the root (`usize::MAX` if none), `[nbody]`.
    pub body_lastdof: Vec<usize>,
    /// Motion subspace column of each dof in its body frame, `[nv]` (for a free joint's
    /// translations it depends on the orientation: see `Data::cdof`).
    pub dof_motion: Vec<Motion>,
    /// Joint properties, `[nv]` (defaults for the free joint's dofs).
    pub dof: Vec<DofProps>,
    /// Actuator on each dof, `[nv]`.
    pub dof_actuator: Vec<Actuator>,
    /// Collision geoms.
    pub geoms: Vec<Geom>,
    /// Name of the link each geom was written under, `[ngeom]`: a fixed or welded link's
    /// geoms move with the body it merged into but keep their link's name (a locked wheel
    /// on a shank). Empty strings for a model built without names.
    pub geom_link: Vec<String>,
    /// Numerical settings.
    pub opt: Options,
}

impl Model {
    /// Assembles a model from bodies given parent-before-child.
    ///
    /// # Panics
    /// If a parent index does not precede its child or a non-root joint is `Fixed`/`Free`
    /// (the URDF loader checks these and returns errors first).
    pub fn new(bodies: Vec<BodySpec>, geoms: Vec<Geom>, opt: Options) -> Model {
        let n = bodies.len();
        let mut m = Model {
            nq: 0,
            nv: 0,
            body_name: Vec::with_capacity(n),
            body_parent: Vec::with_capacity(n),
            body_joint: Vec::with_capacity(n),
            joint_name: Vec::with_capacity(n),
            body_pos: Vec::with_capacity(n),
            body_rot: Vec::with_capacity(n),
            body_inertia: Vec::with_capacity(n),
            body_qposadr: Vec::with_capacity(n),
            body_dofadr: Vec::with_capacity(n),
            dof_body: Vec::new(),
            dof_parent: Vec::new(),
            dof_path_list: Vec::new(),
            dof_path_adr: Vec::new(),
            dof_path_branch: Vec::new(),
            dof_meet: Vec::new(),
            dof_motion: Vec::new(),
            body_lastdof: Vec::with_capacity(n),
            dof: Vec::new(),
            dof_actuator: Vec::new(),
            geom_link: vec![String::new(); geoms.len()],
            geoms,
            opt,
        };
        for (b, spec) in bodies.into_iter().enumerate() {
            assert!(
                spec.parent == WORLD || spec.parent < b,
                "body {b}: parent must come first"
            );
            if spec.parent != WORLD {
                assert!(
                    matches!(spec.joint, JointKind::Revolute { .. }),
                    "body {b}: only roots may have free or fixed joints"
                );
            }
            m.body_qposadr.push(m.nq);
            m.body_dofadr.push(m.nv);
            // The last dof on the path from this body to the root.
            let mut last = WORLD;
            let mut p = spec.parent;
            while p != WORLD {
                let nvp = m.body_joint[p].nv();
                if nvp > 0 {
                    last = m.body_dofadr[p] + nvp - 1;
                    break;
                }
                p = m.body_parent[p];
            }
            for k in 0..spec.joint.nv() {
                m.dof_body.push(b);
                m.dof_parent.push(if k == 0 { last } else { m.nv + k - 1 });
                m.dof_motion.push(match spec.joint {
                    // Free joint: three translations (linear first), then three rotations.
                    JointKind::Free if k < 3 => Motion::new(DVec3::ZERO, DVec3::AXES[k]),
                    JointKind::Free => Motion::new(DVec3::AXES[k - 3], DVec3::ZERO),
                    JointKind::Revolute { axis } => Motion::new(axis, DVec3::ZERO),
                    JointKind::Fixed => unreachable!(),
                });
                m.dof.push(if spec.joint == JointKind::Free {
                    DofProps::default()
                } else {
                    spec.dof
                });
                m.dof_actuator.push(Actuator::None);
            }
            m.body_lastdof.push(if spec.joint.nv() > 0 {
                m.nv + spec.joint.nv() - 1
            } else {
                last
            });
            m.nq += spec.joint.nq();
            m.nv += spec.joint.nv();
            m.body_name.push(spec.name);
            m.body_parent.push(spec.parent);
            m.body_joint.push(spec.joint);
            m.joint_name.push(spec.joint_name);
            m.body_pos.push(spec.pos);
            m.body_rot.push(spec.rot);
            m.body_inertia.push(spec.inertia);
        }
        for d in 0..m.nv {
            m.dof_path_adr.push(m.dof_path_list.len());
            let mut k = d;
            while k != usize::MAX {
                m.dof_path_list.push(k);
                k = m.dof_parent[k];
            }
        }
        m.dof_path_adr.push(m.dof_path_list.len());
        let floating = m.floating();
        for d in 0..m.nv {
            let path = m.dof_path(d);
            let n = path.len();
            let on_base = floating && n > FREE_DOFS && path[n - FREE_DOFS..] == [5, 4, 3, 2, 1, 0];
            m.dof_path_branch
                .push(if on_base { n - FREE_DOFS } else { n });
        }
        for a in 0..m.nv {
            for b in 0..m.nv {
                let shared = m.dof_path(a).iter().filter(|k| m.dof_path(b).contains(k));
                m.dof_meet.push(shared.max().map_or(0, |k| k + 1));
            }
        }
        m
    }

    /// Dof `d`'s path to the root: `d`, its parent dof, ..., the root dof (empty for
    /// `usize::MAX`, a body with no dof on its path). Row `d` of the sparse `qm` and `qld`
    /// holds the entries `(d, path[k])` at `dof_path_adr[d] + k`.
    #[inline]
    pub fn dof_path(&self, d: usize) -> &[usize] {
        if d == usize::MAX {
            return &[];
        }
        &self.dof_path_list[self.dof_path_adr[d]..self.dof_path_adr[d + 1]]
    }

    /// Non-zeros of one triangle of the mass matrix (with the diagonal): the length of the
    /// sparse `qm` and `qld`.
    pub fn nnz_m(&self) -> usize {
        self.dof_path_list.len()
    }

    /// Number of bodies.
    pub fn nbody(&self) -> usize {
        self.body_parent.len()
    }

    /// Total mass (kg).
    pub fn total_mass(&self) -> f64 {
        self.body_inertia.iter().map(|i| i.mass).sum()
    }

    /// Whether body 0 is a floating base.
    pub fn floating(&self) -> bool {
        self.body_joint.first() == Some(&JointKind::Free)
    }

    /// Gravity vector.
    pub fn gravity(&self) -> DVec3 {
        DVec3::from_array(self.opt.gravity)
    }

    /// Index of the body named `name`.
    pub fn body_id(&self, name: &str) -> Option<usize> {
        self.body_name.iter().position(|n| n == name)
    }

    /// Dof index of the one-dof joint named `name`.
    pub fn joint_dof(&self, name: &str) -> Option<usize> {
        let b = self.joint_name.iter().position(|n| n == name)?;
        (self.body_joint[b].nv() == 1).then(|| self.body_dofadr[b])
    }

    /// Qpos index of the one-dof joint named `name`.
    pub fn joint_qpos(&self, name: &str) -> Option<usize> {
        let b = self.joint_name.iter().position(|n| n == name)?;
        (self.body_joint[b].nv() == 1).then(|| self.body_qposadr[b])
    }

    /// Qpos index of the position coordinate of dof `d` (one-dof joints only).
    pub fn dof_qposadr(&self, d: usize) -> usize {
        let b = self.dof_body[d];
        self.body_qposadr[b] + (d - self.body_dofadr[b])
    }

    /// The reference configuration: base at the origin, identity orientation, joints at 0.
    pub fn qpos0(&self) -> Vec<f64> {
        let mut q = vec![0.0; self.nq];
        for b in 0..self.nbody() {
            if self.body_joint[b] == JointKind::Free {
                q[self.body_qposadr[b] + 3] = 1.0;
            }
        }
        q
    }
}

/// Dofs of a free joint.
pub const FREE_DOFS: usize = 6;

/// Writes a base pose into a free joint's qpos (`pos` then quaternion w, x, y, z).
pub fn set_free_pose(q: &mut [f64], pos: DVec3, quat: DQuat) {
    q[0] = pos.x;
    q[1] = pos.y;
    q[2] = pos.z;
    q[3] = quat.w;
    q[4] = quat.x;
    q[5] = quat.y;
    q[6] = quat.z;
}

/// Reads a base pose from a free joint's qpos.
pub fn free_pose(q: &[f64]) -> (DVec3, DQuat) {
    (
        DVec3::new(q[0], q[1], q[2]),
        DQuat::from_xyzw(q[4], q[5], q[6], q[3]),
    )
}
