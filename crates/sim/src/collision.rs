//! Narrow phase between each body's collision primitives and the ground.
//!
//! The ground is anything that answers "height and normal at (x, y)" ([`Ground`]), so a
//! plane and a heightfield share every shape routine. Each shape yields its candidate deepest
//! points (sphere: one; capsule: two; box: eight corners; cylinder: the lowest rim point of
//! each cap, plus three more rim points of the lower cap when it faces the ground); a point
//! becomes a contact when its gap to the ground's tangent plane is below a margin: a small
//! fixed one plus twice the distance the point could close within a step at its current
//! approach speed (speculative contacts: a falling body is caught at the surface, and points
//! that are neither touching nor approaching cost no constraint rows).
//! Self-collision is off: robots here only touch the ground.

use glam::{DMat3, DVec3};

use crate::data::{Contact, Data, MAX_CONTACTS};
use crate::model::{Model, Shape};

/// The ground the robot stands on.
pub trait Ground: Sync {
    /// Height of the surface at `(x, y)` and its unit upward normal there.
    fn height_normal(&self, x: f64, y: f64) -> (f64, DVec3);
}

/// An infinite plane `normal . p = offset`, normal pointing up (`normal.z > 0`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: DVec3,
    /// Offset along the normal.
    pub offset: f64,
}

impl Plane {
    /// The horizontal plane `z = 0`.
    pub fn flat() -> Plane {
        Plane { normal: DVec3::Z, offset: 0.0 }
    }

    /// A plane through the origin inclined by `angle` (rad) about the world y axis
    /// (rising towards -x), for slope tests.
    pub fn incline(angle: f64) -> Plane {
        Plane { normal: DVec3::new(angle.sin(), 0.0, angle.cos()), offset: 0.0 }
    }
}

impl Ground for Plane {
    #[inline]
    fn height_normal(&self, x: f64, y: f64) -> (f64, DVec3) {
        let n = self.normal;
        ((self.offset - n.x * x - n.y * y) / n.z, n)
    }
}

/// Signed distance (along the normal) from `p` to the ground's tangent plane below it.
#[inline]
fn gap_at<G: Ground + ?Sized>(ground: &G, p: DVec3) -> (f64, DVec3) {
    let (h, n) = ground.height_normal(p.x, p.y);
    ((p.z - h) * n.z, n)
}

/// Tangent basis for a normal, chosen deterministically.
#[inline]
pub fn tangents(n: DVec3) -> (DVec3, DVec3) {
    let seed = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let t1 = (seed - n * n.dot(seed)).normalize();
    (t1, n.cross(t1))
}

struct Sink<'a> {
    out: &'a mut Vec<Contact>,
    margin: f64,
    friction: f64,
    /// Look-ahead time: twice the step.
    horizon: f64,
    /// Speed gained from gravity within one step.
    gravity_dv: f64,
    /// World angular velocity, linear velocity and origin of the current body.
    w: DVec3,
    v: DVec3,
    origin: DVec3,
}

impl Sink<'_> {
    /// Adds the contact of a shape point `p` (already the shape's deepest point along the
    /// normal) whose ground gap is `gap`; `inset` moves the point onto the shape surface
    /// (sphere radius).
    #[inline]
    fn push(&mut self, body: usize, geom: usize, feature: usize, p: DVec3, gap: f64, n: DVec3) {
        if gap >= self.margin {
            // Not touching: keep it only if it approaches fast enough to touch next step.
            let approach = -(self.v + self.w.cross(p - self.origin)).dot(n) + self.gravity_dv;
            if gap >= self.margin + self.horizon * approach.max(0.0) {
                return;
            }
        }
        if self.out.len() >= MAX_CONTACTS {
            return;
        }
        let (t1, t2) = tangents(n);
        self.out.push(Contact {
            body,
            geom,
            feature,
            // Midway between the shape's deepest point and the ground surface.
            point: p - n * (0.5 * gap),
            normal: n,
            t1,
            t2,
            gap,
            friction: self.friction,
            impulse: [0.0; 3],
        });
    }
}

/// Collision stage: body poses (after [`crate::kinematics::fwd_position`]) => `contacts`.
pub fn collide<G: Ground + ?Sized>(model: &Model, data: &mut Data, ground: &G) {
    std::mem::swap(&mut data.contacts, &mut data.contacts_prev);
    data.contacts.clear();
    let dt = model.opt.dt;
    let mut sink = Sink {
        out: &mut data.contacts,
        margin: model.opt.contact_margin,
        friction: data.friction,
        horizon: 2.0 * dt,
        gravity_dv: model.gravity().length() * dt,
        w: DVec3::ZERO,
        v: DVec3::ZERO,
        origin: DVec3::ZERO,
    };
    for (gi, g) in model.geoms.iter().enumerate() {
        let rot: DMat3 = data.xrot[g.body] * g.rot;
        let c = data.xpos[g.body] + data.xrot[g.body] * g.pos;
        sink.w = data.xrot[g.body] * data.cvel[g.body].ang;
        sink.v = data.xrot[g.body] * data.cvel[g.body].lin;
        sink.origin = data.xpos[g.body];
        // Cheap rejection: the bounding sphere is clear of the ground even at full speed.
        let (gap_c, n) = gap_at(ground, c);
        let radius = g.shape.bounding_radius();
        let reach = sink.margin + sink.horizon * ((sink.v + sink.w.cross(c - sink.origin)).length() + sink.w.length() * radius + sink.gravity_dv);
        if gap_c > radius + reach {
            continue;
        }
        let b = g.body;
        match g.shape {
            Shape::Sphere { radius } => {
                let (gap, n) = gap_at(ground, c - n * radius);
                sink.push(b, gi, 0, c - n * radius, gap, n);
            }
            Shape::Capsule { radius, half_length } => {
                let a = rot.z_axis;
                for (k, s) in [-1.0, 1.0].into_iter().enumerate() {
                    let e = c + a * (s * half_length);
                    let (gap, n) = gap_at(ground, e - n * radius);
                    sink.push(b, gi, k, e - n * radius, gap, n);
                }
            }
            Shape::Box { half } => {
                for k in 0..8 {
                    let sx = if k & 1 == 0 { -1.0 } else { 1.0 };
                    let sy = if k & 2 == 0 { -1.0 } else { 1.0 };
                    let sz = if k & 4 == 0 { -1.0 } else { 1.0 };
                    let p = c + rot * DVec3::new(sx * half.x, sy * half.y, sz * half.z);
                    let (gap, n) = gap_at(ground, p);
                    sink.push(b, gi, k, p, gap, n);
                }
            }
            Shape::Cylinder { radius, half_length } => {
                let a = rot.z_axis;
                let na = n.dot(a);
                let radial = n - a * na;
                let len = radial.length();
                // Direction from the axis to the lowest rim point.
                let down = if len > 1e-9 { -radial / len } else { rot.x_axis };
                for (k, s) in [-1.0, 1.0].into_iter().enumerate() {
                    let cap = c + a * (s * half_length);
                    let p = cap + down * radius;
                    let (gap, n) = gap_at(ground, p);
                    sink.push(b, gi, k, p, gap, n);
                }
                // The lower cap faces the ground: add rim points around it so it can rest flat.
                if na.abs() > 0.5 {
                    let s = if na > 0.0 { -1.0 } else { 1.0 };
                    let cap = c + a * (s * half_length);
                    let side = a.cross(down);
                    for (k, dir) in [-down, side, -side].into_iter().enumerate() {
                        let p = cap + dir * radius;
                        let (gap, n) = gap_at(ground, p);
                        sink.push(b, gi, 2 + k, p, gap, n);
                    }
                }
            }
        }
    }
}
