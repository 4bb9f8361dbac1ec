//! Narrow phase between each body's collision primitives and the ground.
//!
//! The ground is anything that answers "height and normal at (x, y)" ([`Ground`]), so a
//! plane and a heightfield share every shape routine. Each shape yields its candidate deepest
//! points (sphere: one; capsule: two; box: eight corners; cylinder: the lowest rim point of
//! each cap, plus six rim points fixed on the lower cap when it faces the ground); a point
//! becomes a contact when its gap to the ground's tangent plane is below a margin: a small
//! fixed one plus twice the distance the point could close within a step at its current
//! approach speed (speculative contacts: a falling body is caught at the surface, and points
//! that are neither touching nor approaching cost no constraint rows).
//! Self-collision is off: robots here only touch the ground.

use glam::{DMat3, DVec3};

use crate::data::{Contact, Data, MAX_CONTACTS};
use crate::model::{Model, Shape};

/// Feature ids from here on are ground vertices (shape points use small ids).
const VERTEX_FEATURE: usize = 16;

/// The ground the robot stands on.
pub trait Ground: Sync {
    /// Height of the surface at `(x, y)` and its unit upward normal there.
    fn height_normal(&self, x: f64, y: f64) -> (f64, DVec3);

    /// Calls `f(id, point)` for the ground's convex vertices within `radius` of `(x, y)` in
    /// increasing `id` (a heightfield's edge and peak samples; a plane has none). Sharp ground
    /// features reach into shapes between the shapes' candidate points; these catch them.
    fn for_each_vertex_near(
        &self,
        _x: f64,
        _y: f64,
        _radius: f64,
        _f: &mut dyn FnMut(usize, DVec3),
    ) {
    }

    /// Whether the ground is one plane (then no point needs a second look-up).
    fn is_planar(&self) -> bool {
        false
    }
}

/// Signed distance from `q` (shape frame) to the shape's surface and the outward normal at
/// the nearest surface point (shape frame).
pub fn shape_distance(shape: &Shape, q: DVec3) -> (f64, DVec3) {
    match *shape {
        Shape::Sphere { radius } => {
            let l = q.length();
            (l - radius, if l > 1e-12 { q / l } else { DVec3::Z })
        }
        Shape::Capsule {
            radius,
            half_length,
        } => {
            let axis = DVec3::new(0.0, 0.0, q.z.clamp(-half_length, half_length));
            let d = q - axis;
            let l = d.length();
            (l - radius, if l > 1e-12 { d / l } else { DVec3::X })
        }
        Shape::Box { half } => {
            let d = q.abs() - half;
            let outside = d.max(DVec3::ZERO);
            let lo = outside.length();
            if lo > 0.0 {
                (lo, (outside * q.signum()) / lo)
            } else {
                // Inside: the nearest face.
                let (k, m) = if d.x >= d.y && d.x >= d.z {
                    (0, d.x)
                } else if d.y >= d.z {
                    (1, d.y)
                } else {
                    (2, d.z)
                };
                let mut n = DVec3::ZERO;
                n[k] = q[k].signum();
                (m, n)
            }
        }
        Shape::Cylinder {
            radius,
            half_length,
        } => {
            let rho = (q.x * q.x + q.y * q.y).sqrt();
            let radial = if rho > 1e-12 {
                DVec3::new(q.x / rho, q.y / rho, 0.0)
            } else {
                DVec3::X
            };
            let axial = DVec3::new(0.0, 0.0, q.z.signum());
            let (dr, dz) = (rho - radius, q.z.abs() - half_length);
            if dr > 0.0 && dz > 0.0 {
                let l = (dr * dr + dz * dz).sqrt();
                (l, (radial * dr + axial * dz) / l)
            } else if dr > dz {
                (dr, radial)
            } else {
                (dz, axial)
            }
        }
    }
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
        Plane {
            normal: DVec3::Z,
            offset: 0.0,
        }
    }

    /// A plane through the origin inclined by `angle` (rad) about the world y axis
    /// (rising towards -x), for slope tests.
    pub fn incline(angle: f64) -> Plane {
        Plane {
            normal: DVec3::new(angle.sin(), 0.0, angle.cos()),
            offset: 0.0,
        }
    }
}

impl Ground for Plane {
    #[inline]
    fn height_normal(&self, x: f64, y: f64) -> (f64, DVec3) {
        let n = self.normal;
        ((self.offset - n.x * x - n.y * y) / n.z, n)
    }

    fn is_planar(&self) -> bool {
        true
    }
}

/// Signed distance (along the normal) from `p` to the ground's tangent plane below it.
#[inline]
fn gap_at<G: Ground + ?Sized>(ground: &G, p: DVec3) -> (f64, DVec3) {
    let (h, n) = ground.height_normal(p.x, p.y);
    ((p.z - h) * n.z, n)
}

/// Signed distance from `p` to the plane of the ground at `(q.x, q.y)`.
#[inline]
fn gap_to_plane_at<G: Ground + ?Sized>(ground: &G, p: DVec3, q: DVec3) -> (f64, DVec3) {
    let (h, n) = ground.height_normal(q.x, q.y);
    ((p - DVec3::new(q.x, q.y, h)).dot(n), n)
}

/// Deepest point of a sphere against the ground: along the normal under the centre, refined
/// once with the normal under that first guess.
#[inline]
fn deepest_on_sphere<G: Ground + ?Sized>(ground: &G, c: DVec3, radius: f64, n: DVec3) -> DVec3 {
    let p = c - n * radius;
    let (_, n2) = ground.height_normal(p.x, p.y);
    c - n2 * radius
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
    /// The ground is one plane.
    planar: bool,
    /// World angular velocity, linear velocity and origin of the current body.
    w: DVec3,
    v: DVec3,
    origin: DVec3,
}

impl Sink<'_> {
    /// Adds the contact of a shape point `p` (the shape's deepest point along the normal).
    #[inline]
    fn push<G: Ground + ?Sized>(
        &mut self,
        ground: &G,
        body: usize,
        geom: usize,
        feature: usize,
        p: DVec3,
    ) {
        // The ground under the point now, and under where it will be after a step: on a
        // heightfield a point sliding over an edge meets the next triangle's plane, which the
        // current one does not know about. The nearer plane makes the contact.
        let vp = self.v + self.w.cross(p - self.origin);
        let (mut gap, mut n) = gap_at(ground, p);
        let ahead = p + vp * self.horizon * 0.5;
        if !self.planar && (ahead.x - p.x).abs() + (ahead.y - p.y).abs() > 1e-9 {
            let (g2, n2) = gap_to_plane_at(ground, p, ahead);
            if g2 < gap {
                gap = g2;
                n = n2;
            }
        }
        if gap >= self.margin {
            // Not touching: keep it only if it approaches fast enough to touch next step.
            let approach = -vp.dot(n) + self.gravity_dv;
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
        planar: ground.is_planar(),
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
        let reach = sink.margin
            + sink.horizon
                * ((sink.v + sink.w.cross(c - sink.origin)).length()
                    + sink.w.length() * radius
                    + sink.gravity_dv);
        if gap_c > radius + reach {
            continue;
        }
        let b = g.body;
        match g.shape {
            Shape::Sphere { radius } => {
                sink.push(ground, b, gi, 0, deepest_on_sphere(ground, c, radius, n));
            }
            Shape::Capsule {
                radius,
                half_length,
            } => {
                let a = rot.z_axis;
                for (k, s) in [-1.0, 1.0].into_iter().enumerate() {
                    let e = c + a * (s * half_length);
                    sink.push(ground, b, gi, k, deepest_on_sphere(ground, e, radius, n));
                }
            }
            Shape::Box { half } => {
                for k in 0..8 {
                    let sx = if k & 1 == 0 { -1.0 } else { 1.0 };
                    let sy = if k & 2 == 0 { -1.0 } else { 1.0 };
                    let sz = if k & 4 == 0 { -1.0 } else { 1.0 };
                    let p = c + rot * DVec3::new(sx * half.x, sy * half.y, sz * half.z);
                    sink.push(ground, b, gi, k, p);
                }
            }
            Shape::Cylinder {
                radius,
                half_length,
            } => {
                let a = rot.z_axis;
                let na = n.dot(a);
                let radial = n - a * na;
                let len = radial.length();
                // Direction from the axis to the lowest rim point.
                let down = if len > 1e-9 {
                    -radial / len
                } else {
                    rot.x_axis
                };
                for (k, s) in [-1.0, 1.0].into_iter().enumerate() {
                    let cap = c + a * (s * half_length);
                    // Refine once with the ground normal under the first guess: over a terrain
                    // edge the normal under the centre is not the one under the rim.
                    let p = cap + down * radius;
                    let (_, n2) = ground.height_normal(p.x, p.y);
                    let r2 = n2 - a * n2.dot(a);
                    let l2 = r2.length();
                    let p = if l2 > 1e-9 {
                        cap - r2 * (radius / l2)
                    } else {
                        p
                    };
                    sink.push(ground, b, gi, k, p);
                }
                // The lower cap faces the ground: six rim points fixed to the cylinder, so it
                // can rest flat and a wobbling disk keeps constraining the same material
                // points (the lowest point alone would slide around the rim between steps).
                if na.abs() > 0.5 {
                    let s = if na > 0.0 { -1.0 } else { 1.0 };
                    let cap = c + a * (s * half_length);
                    for k in 0..6 {
                        let ang = k as f64 * std::f64::consts::FRAC_PI_3;
                        let dir = rot.x_axis * ang.cos() + rot.y_axis * ang.sin();
                        let p = cap + dir * radius;
                        sink.push(ground, b, gi, 2 + k, p);
                    }
                }
            }
        }
        // Convex ground vertices (edges of boxes and stairs, peaks) that reach into the shape.
        let rot_t = rot.transpose();
        let mut vertex = |id: usize, v: DVec3| {
            let (dist, n_local) = shape_distance(&g.shape, rot_t * (v - c));
            // The ground pushes the body away from the vertex.
            let n = -(rot * n_local);
            let approach = -(sink.v + sink.w.cross(v - sink.origin)).dot(n) + sink.gravity_dv;
            if dist >= sink.margin + sink.horizon * approach.max(0.0)
                || sink.out.len() >= MAX_CONTACTS
            {
                return;
            }
            let (t1, t2) = tangents(n);
            sink.out.push(Contact {
                body: b,
                geom: gi,
                feature: VERTEX_FEATURE + id,
                point: v,
                normal: n,
                t1,
                t2,
                gap: dist,
                friction: sink.friction,
                impulse: [0.0; 3],
            });
        };
        ground.for_each_vertex_near(c.x, c.y, radius + sink.margin, &mut vertex);
    }
    // Warm starting matches contacts by (geom, feature) in sorted order.
    data.contacts.sort_unstable_by_key(|c| (c.geom, c.feature));
}
