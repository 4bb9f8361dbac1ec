//! Spatial (6D) algebra after Featherstone, *Rigid Body Dynamics Algorithms* (RBDA), ch. 2.
//!
//! Motion vectors are `(angular, linear)`, force vectors `(moment, force)`, both expressed in
//! some body frame at that frame's origin. A [`Transform`] `X` from frame A to frame B holds
//! `rot = E` (A coordinates to B coordinates) and `trans = r` (B's origin in A coordinates),
//! so that `X = rot(E) * xlt(r)` as in RBDA eq. 2.24.

use glam::{DMat3, DVec3};

/// Skew-symmetric matrix of `v`: `skew(v) * w == v.cross(w)`.
#[inline]
pub fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    )
}

/// A spatial motion vector (velocity or acceleration): angular part first.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Motion {
    /// Angular part (rad/s or rad/s^2).
    pub ang: DVec3,
    /// Linear part at the frame origin (m/s or m/s^2).
    pub lin: DVec3,
}

/// A spatial force vector: moment about the frame origin, then force.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Force {
    /// Moment about the frame origin (N m).
    pub ang: DVec3,
    /// Force (N).
    pub lin: DVec3,
}

impl Motion {
    /// The zero motion.
    pub const ZERO: Motion = Motion {
        ang: DVec3::ZERO,
        lin: DVec3::ZERO,
    };

    /// Builds a motion from its angular and linear parts.
    #[inline]
    pub fn new(ang: DVec3, lin: DVec3) -> Self {
        Motion { ang, lin }
    }

    /// Motion cross product `self x m` (RBDA eq. 2.31).
    #[inline]
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion {
            ang: self.ang.cross(m.ang),
            lin: self.ang.cross(m.lin) + self.lin.cross(m.ang),
        }
    }

    /// Force cross product `self x* f` (RBDA eq. 2.32).
    #[inline]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force {
            ang: self.ang.cross(f.ang) + self.lin.cross(f.lin),
            lin: self.ang.cross(f.lin),
        }
    }

    /// Power pairing `self . f`.
    #[inline]
    pub fn dot(&self, f: &Force) -> f64 {
        self.ang.dot(f.ang) + self.lin.dot(f.lin)
    }

    /// `self * s`.
    #[inline]
    pub fn scale(&self, s: f64) -> Motion {
        Motion {
            ang: self.ang * s,
            lin: self.lin * s,
        }
    }
}

impl std::ops::Add for Motion {
    type Output = Motion;
    #[inline]
    fn add(self, o: Motion) -> Motion {
        Motion {
            ang: self.ang + o.ang,
            lin: self.lin + o.lin,
        }
    }
}

impl std::ops::AddAssign for Motion {
    #[inline]
    fn add_assign(&mut self, o: Motion) {
        self.ang += o.ang;
        self.lin += o.lin;
    }
}

impl std::ops::Sub for Motion {
    type Output = Motion;
    #[inline]
    fn sub(self, o: Motion) -> Motion {
        Motion {
            ang: self.ang - o.ang,
            lin: self.lin - o.lin,
        }
    }
}

impl Force {
    /// The zero force.
    pub const ZERO: Force = Force {
        ang: DVec3::ZERO,
        lin: DVec3::ZERO,
    };

    /// `self * s`.
    #[inline]
    pub fn scale(&self, s: f64) -> Force {
        Force {
            ang: self.ang * s,
            lin: self.lin * s,
        }
    }
}

impl std::ops::Add for Force {
    type Output = Force;
    #[inline]
    fn add(self, o: Force) -> Force {
        Force {
            ang: self.ang + o.ang,
            lin: self.lin + o.lin,
        }
    }
}

impl std::ops::AddAssign for Force {
    #[inline]
    fn add_assign(&mut self, o: Force) {
        self.ang += o.ang;
        self.lin += o.lin;
    }
}

impl std::ops::Sub for Force {
    type Output = Force;
    #[inline]
    fn sub(self, o: Force) -> Force {
        Force {
            ang: self.ang - o.ang,
            lin: self.lin - o.lin,
        }
    }
}

impl std::ops::SubAssign for Force {
    #[inline]
    fn sub_assign(&mut self, o: Force) {
        self.ang -= o.ang;
        self.lin -= o.lin;
    }
}

/// Plücker transform from frame A (parent) to frame B (child).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// `E`: rotates A coordinates into B coordinates.
    pub rot: DMat3,
    /// `r`: B's origin in A coordinates.
    pub trans: DVec3,
}

impl Default for Transform {
    fn default() -> Self {
        Transform::IDENTITY
    }
}

impl Transform {
    /// The identity transform.
    pub const IDENTITY: Transform = Transform {
        rot: DMat3::IDENTITY,
        trans: DVec3::ZERO,
    };

    /// Transform to a child frame at `pos` whose axes are the columns of `orient` (both in
    /// parent coordinates): `E = orient^T`.
    #[inline]
    pub fn from_pose(orient: DMat3, pos: DVec3) -> Self {
        Transform {
            rot: orient.transpose(),
            trans: pos,
        }
    }

    /// `X m`: a motion in A coordinates to B coordinates.
    #[inline]
    pub fn apply_motion(&self, m: &Motion) -> Motion {
        Motion {
            ang: self.rot * m.ang,
            lin: self.rot * (m.lin - self.trans.cross(m.ang)),
        }
    }

    /// `X^-1 m`: a motion in B coordinates to A coordinates.
    #[inline]
    pub fn inv_apply_motion(&self, m: &Motion) -> Motion {
        let ang = self.rot.transpose() * m.ang;
        Motion {
            ang,
            lin: self.rot.transpose() * m.lin + self.trans.cross(ang),
        }
    }

    /// `X* f`: a force in A coordinates to B coordinates.
    #[inline]
    pub fn apply_force(&self, f: &Force) -> Force {
        Force {
            ang: self.rot * (f.ang - self.trans.cross(f.lin)),
            lin: self.rot * f.lin,
        }
    }

    /// `X^T f` (= `(X*)^-1 f`): a force in B coordinates to A coordinates.
    #[inline]
    pub fn inv_apply_force(&self, f: &Force) -> Force {
        let lin = self.rot.transpose() * f.lin;
        Force {
            ang: self.rot.transpose() * f.ang + self.trans.cross(lin),
            lin,
        }
    }

    /// Composition `self * other`: first `other` (A to B), then `self` (B to C).
    #[inline]
    pub fn compose(&self, other: &Transform) -> Transform {
        Transform {
            rot: self.rot * other.rot,
            trans: other.trans + other.rot.transpose() * self.trans,
        }
    }
}

/// Rigid-body spatial inertia in a body frame: mass `m`, first moment `h = m c` and the
/// rotational inertia `io` about the frame origin (RBDA eq. 2.62).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidInertia {
    /// Mass (kg).
    pub mass: f64,
    /// First moment of mass `m c` (kg m).
    pub h: DVec3,
    /// Rotational inertia about the frame origin (kg m^2).
    pub io: DMat3,
}

impl Default for RigidInertia {
    fn default() -> Self {
        RigidInertia {
            mass: 0.0,
            h: DVec3::ZERO,
            io: DMat3::ZERO,
        }
    }
}

impl RigidInertia {
    /// From mass, centre of mass `com` and inertia `i_com` about the CoM (frame axes).
    pub fn from_com(mass: f64, com: DVec3, i_com: DMat3) -> Self {
        // Parallel axis: I_o = I_c - m [c]x [c]x.
        let cx = skew(com);
        RigidInertia {
            mass,
            h: com * mass,
            io: i_com - cx * cx * mass,
        }
    }

    /// Centre of mass in the frame (the origin for a massless body).
    pub fn com(&self) -> DVec3 {
        if self.mass > 0.0 {
            self.h / self.mass
        } else {
            DVec3::ZERO
        }
    }

    /// Inertia about the centre of mass, frame axes.
    pub fn inertia_at_com(&self) -> DMat3 {
        let cx = skew(self.com());
        self.io + cx * cx * self.mass
    }

    /// `I v`: momentum of a body moving with `v`.
    #[inline]
    pub fn mul_motion(&self, v: &Motion) -> Force {
        Force {
            ang: self.io * v.ang + self.h.cross(v.lin),
            lin: v.lin * self.mass - self.h.cross(v.ang),
        }
    }

    /// `X^T I X`: this inertia (given in child frame B) expressed in parent frame A, where
    /// `x` transforms A to B.
    pub fn to_parent(&self, x: &Transform) -> RigidInertia {
        self.in_frame(x.rot.transpose(), x.trans)
    }

    /// This inertia, given in a frame B whose orientation and origin in frame A are `rot`
    /// and `pos`, expressed in A (`to_parent` of `Transform::from_pose(rot, pos)`), with no
    /// matrix transposed. Not inlined: inside a loop over bodies the
    /// compiler vectorised four bodies at once with gather loads, which made the
    /// common-frame stage 9% of a step.
    pub fn in_frame(&self, rot: DMat3, pos: DVec3) -> RigidInertia {
        self.in_frame_at(&rot, &pos, &DVec3::ZERO)
    }

    /// [`RigidInertia::in_frame`] with B's origin at `pos - origin`. By reference: a pose
    /// the caller had just stored for the call was read back before the stores landed (a
    /// stalled load was a fifth of its samples).
    #[inline(never)]
    pub fn in_frame_at(&self, rot: &DMat3, pos: &DVec3, origin: &DVec3) -> RigidInertia {
        let (rot, r) = (*rot, *pos - *origin);
        let h_rot = rot * self.h;
        // rot io rot^T, column j = sum_l (rot io)_l rot_jl.
        let t = rot * self.io;
        let col = |j: usize| {
            t.x_axis * rot.x_axis[j] + t.y_axis * rot.y_axis[j] + t.z_axis * rot.z_axis[j]
        };
        let io_rot = DMat3::from_cols(col(0), col(1), col(2));
        // With [a]x [b]x = b a^T - (a . b) I, the shift terms are outer products:
        // [h]x [r]x + [r]x [h]x = r h^T + h r^T - 2 (r . h) I, [r]x [r]x = r r^T - |r|^2 I.
        let outer = |a: DVec3, b: DVec3| DMat3::from_cols(a * b.x, a * b.y, a * b.z);
        let shift = outer(r, h_rot) + outer(h_rot, r) + outer(r, r) * self.mass;
        let diag = 2.0 * r.dot(h_rot) + r.length_squared() * self.mass;
        RigidInertia {
            mass: self.mass,
            h: h_rot + r * self.mass,
            io: io_rot - shift + DMat3::from_diagonal(DVec3::splat(diag)),
        }
    }

    /// As a dense articulated inertia.
    pub fn to_articulated(&self) -> ArticulatedInertia {
        let hx = skew(self.h);
        ArticulatedInertia {
            ang: self.io,
            cross: hx,
            lin: DMat3::from_diagonal(DVec3::splat(self.mass)),
        }
    }
}

impl std::ops::Add for RigidInertia {
    type Output = RigidInertia;
    fn add(self, o: RigidInertia) -> RigidInertia {
        RigidInertia {
            mass: self.mass + o.mass,
            h: self.h + o.h,
            io: self.io + o.io,
        }
    }
}

impl std::ops::AddAssign for RigidInertia {
    fn add_assign(&mut self, o: RigidInertia) {
        self.mass += o.mass;
        self.h += o.h;
        self.io += o.io;
    }
}

/// A symmetric 6x6 articulated-body inertia in 3x3 blocks: `[[ang, cross], [cross^T, lin]]`,
/// so that `f = I v` reads `f.ang = ang w + cross v`, `f.lin = cross^T w + lin v`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArticulatedInertia {
    /// Angular-angular block (symmetric).
    pub ang: DMat3,
    /// Angular-linear block.
    pub cross: DMat3,
    /// Linear-linear block (symmetric).
    pub lin: DMat3,
}

impl Default for ArticulatedInertia {
    fn default() -> Self {
        ArticulatedInertia {
            ang: DMat3::ZERO,
            cross: DMat3::ZERO,
            lin: DMat3::ZERO,
        }
    }
}

impl ArticulatedInertia {
    /// `I v`.
    #[inline]
    pub fn mul_motion(&self, v: &Motion) -> Force {
        Force {
            ang: self.ang * v.ang + self.cross * v.lin,
            lin: self.cross.transpose() * v.ang + self.lin * v.lin,
        }
    }

    /// `X^T I X` for `x` from parent A to child B (block form of RBDA eq. 2.66).
    #[inline]
    pub fn to_parent(&self, x: &Transform) -> ArticulatedInertia {
        let e = x.rot;
        let et = e.transpose();
        let a = et * self.ang * e;
        let h = et * self.cross * e;
        let m = et * self.lin * e;
        let rx = skew(x.trans);
        let ht = h.transpose();
        ArticulatedInertia {
            ang: a - h * rx + rx * ht - rx * m * rx,
            cross: h + rx * m,
            lin: m,
        }
    }

    /// `self - u u^T / d` for a force-like column `u`.
    #[inline]
    pub fn sub_outer(&mut self, u: &Force, inv_d: f64) {
        let ua = u.ang;
        let ul = u.lin;
        self.ang -= outer(ua, ua) * inv_d;
        self.cross -= outer(ua, ul) * inv_d;
        self.lin -= outer(ul, ul) * inv_d;
    }

    /// The 6x6 matrix, rows and columns ordered `(ang, lin)`.
    pub fn to_matrix(&self) -> [[f64; 6]; 6] {
        let mut m = [[0.0; 6]; 6];
        for r in 0..3 {
            for c in 0..3 {
                m[r][c] = self.ang.col(c)[r];
                m[r][c + 3] = self.cross.col(c)[r];
                m[r + 3][c] = self.cross.col(r)[c];
                m[r + 3][c + 3] = self.lin.col(c)[r];
            }
        }
        m
    }
}

impl std::ops::AddAssign for ArticulatedInertia {
    fn add_assign(&mut self, o: ArticulatedInertia) {
        self.ang += o.ang;
        self.cross += o.cross;
        self.lin += o.lin;
    }
}

/// `a b^T`.
#[inline]
pub fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(axis: DVec3, angle: f64) -> DMat3 {
        DMat3::from_axis_angle(axis.normalize(), angle)
    }

    #[test]
    fn motion_force_duality_is_preserved_by_transforms() {
        let x = Transform::from_pose(
            rot(DVec3::new(1.0, 2.0, 0.5), 0.7),
            DVec3::new(0.3, -0.2, 0.9),
        );
        let m = Motion::new(DVec3::new(0.1, -0.4, 2.0), DVec3::new(1.5, 0.2, -0.7));
        let f = Force {
            ang: DVec3::new(-1.0, 0.3, 0.2),
            lin: DVec3::new(0.5, 0.5, -2.0),
        };
        // Power is frame independent: (X m) . (X* f) = m . f.
        let p0 = m.dot(&f);
        let p1 = x.apply_motion(&m).dot(&x.apply_force(&f));
        assert!((p0 - p1).abs() < 1e-12);
        let back = x.inv_apply_motion(&x.apply_motion(&m));
        assert!((back.ang - m.ang).length() < 1e-12 && (back.lin - m.lin).length() < 1e-12);
        let fb = x.inv_apply_force(&x.apply_force(&f));
        assert!((fb.ang - f.ang).length() < 1e-12 && (fb.lin - f.lin).length() < 1e-12);
    }

    #[test]
    fn inertia_transform_matches_dense_congruence() {
        let (orient, pos) = (
            rot(DVec3::new(0.2, 1.0, -0.5), 1.1),
            DVec3::new(0.1, 0.4, -0.3),
        );
        let x = Transform::from_pose(orient, pos);
        let i_c = DMat3::from_cols(
            DVec3::new(0.3, 0.01, -0.02),
            DVec3::new(0.01, 0.2, 0.03),
            DVec3::new(-0.02, 0.03, 0.25),
        );
        let rb = RigidInertia::from_com(2.5, DVec3::new(0.05, -0.1, 0.2), i_c);
        // Momentum of a motion given in parent coordinates, computed both ways.
        let v_parent = Motion::new(DVec3::new(0.4, -1.2, 0.3), DVec3::new(-0.5, 0.8, 1.9));
        let f_child = rb.mul_motion(&x.apply_motion(&v_parent));
        let want = x.inv_apply_force(&f_child);
        let got = rb.to_parent(&x).mul_motion(&v_parent);
        assert!((want.ang - got.ang).length() < 1e-12 && (want.lin - got.lin).length() < 1e-12);
        let got_a = rb.to_articulated().to_parent(&x).mul_motion(&v_parent);
        assert!((want.ang - got_a.ang).length() < 1e-12 && (want.lin - got_a.lin).length() < 1e-12);
        let got_f = rb.in_frame(orient, pos).mul_motion(&v_parent);
        assert!((want.ang - got_f.ang).length() < 1e-12 && (want.lin - got_f.lin).length() < 1e-12);
    }

    #[test]
    fn compose_matches_sequential_application() {
        let a = Transform::from_pose(rot(DVec3::X, 0.3), DVec3::new(1.0, 0.0, 0.2));
        let b = Transform::from_pose(
            rot(DVec3::new(0.0, 1.0, 1.0), -0.8),
            DVec3::new(0.0, -0.5, 0.1),
        );
        let m = Motion::new(DVec3::new(0.1, 0.2, 0.3), DVec3::new(-0.3, 0.5, 0.7));
        let seq = b.apply_motion(&a.apply_motion(&m));
        let comp = b.compose(&a).apply_motion(&m);
        assert!((seq.ang - comp.ang).length() < 1e-12 && (seq.lin - comp.lin).length() < 1e-12);
    }
}
