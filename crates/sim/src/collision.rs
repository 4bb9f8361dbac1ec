//! Narrow phase between each body's collision primitives and the ground.
//!
//! The ground is anything that answers "height and normal at (x, y)" ([`Ground`]), so a
//! plane and a heightfield share every shape routine. Each shape yields its candidate deepest
//! points: for each distinct normal of the ground's faces under it, its deepest point along
//! that normal (sphere: one; capsule: one per end; cylinder: one per cap's rim), which counts
//! only where it meets a face of that normal; a box yields its eight corners, and a cylinder
//! six rim points fixed on a cap that faces the ground. On a heightfield the ground's own
//! sharp features (convex vertices, and ridges between them) that reach into a shape are
//! points too. A point becomes a contact when its gap to the ground's tangent plane is below
//! a margin: a small fixed one plus twice the distance the point could close within a step
//! at its current approach speed (speculative contacts: a falling body is caught at the
//! surface, and points that are neither touching nor approaching cost no constraint rows).
//!
//! Each point also carries where the unconstrained step would take it along the integrator's
//! real path ([`crate::kinematics::predict_poses`]): a swinging link or a tilting wheel moves
//! on an arc, and the contact's `advance` lets the solver take up what its linear model
//! misses. Below a heightfield a point's depth is its distance to the nearest surface point,
//! not to the plane under it (which near a step's edge can be ten times deeper).
//! Self-collision is off: robots here only touch the ground.

use glam::{DMat3, DVec3};

use crate::data::{Contact, Data, MAX_CONTACTS};
use crate::model::{Model, Shape, WORLD};
use crate::spatial::Motion;

/// Feature ids from here on are ground vertices (shape points use small ids).
const VERTEX_FEATURE: usize = 16;

/// Feature ids from here on are ground ridges (edges), after the vertices.
const EDGE_FEATURE: usize = 1 << 39;

/// Feature ids from here on are a shape's deepest points along one ground normal (the id
/// encodes the normal, so a contact keeps its id, and its warm start, while that face is
/// near).
const NORMAL_FEATURE: usize = 1 << 40;

/// Marks a point's second contact, with the face ahead of it where two faces fold up
/// ([`Sink::push`]).
const FOLD: usize = 1 << 61;

/// Marks a second pass's contact of a point the first pass also made a contact of, along
/// another face's normal ([`Sink::offer`]); above every other feature id.
const OTHER_FACE: usize = 1 << 62;

/// At most this many distinct ground normals near one shape are used (rough ground near a
/// wheel has up to about 30; the face under the shape's centre comes first, then the cells
/// row by row, and the first ones are kept). With 12, a KYON wheel falling onto rough ground
/// missed the face it met: 8 of 1000 falls went deeper than 1 cm, against 4 with 40.
const MAX_NORMALS: usize = 40;

/// The feature id of a shape's `k`-th deepest point along the ground normal `m`.
#[inline]
fn normal_feature(m: DVec3, k: usize) -> usize {
    let q = |x: f64| ((x + 1.0) * 1e4).round() as usize;
    NORMAL_FEATURE + ((q(m.x) * 20_001 + q(m.y)) * 2 + k)
}

/// At most this many of one shape end's deepest points along distinct ground normals make
/// contacts, those of smallest gap: a link lying on rough ground meets a dozen faces at
/// nearly one point, and their contacts would crowd out the rest of the robot's (with 40
/// normals and no such bound, one KYON hip cylinder took 33 contacts).
const NORMAL_KEEP: usize = 4;

/// Share of a wheel's lowest point's speed in any direction that counts as approach when
/// deciding whether it needs a speculative contact. Measured over 1000 Go2-W falls and the
/// flailing benchmark: 0 misses whipped wheels (14.8 mm deep); 0.1 keeps every fall under
/// 8 mm for 6% more contacts when flailing; the same share on every point costs 30% more.
const SIDEWAYS: f64 = 0.1;

/// Cosine and sine of the six fixed rim points' angles, 60 degrees apart.
const RIM_SIX: [(f64, f64); 6] = [
    (1.0, 0.0),
    (0.5, 0.866_025_403_784_438_6),
    (-0.5, 0.866_025_403_784_438_6),
    (-1.0, 0.0),
    (-0.5, -0.866_025_403_784_438_6),
    (0.5, -0.866_025_403_784_438_6),
];

/// The golden ratio's inverse, for the search along a ridge.
const GOLDEN: f64 = 0.618_033_988_749_895;

/// Golden-section steps along a ridge: 0.618^12 of a 0.1 m edge is 0.3 mm.
const EDGE_SEARCH: usize = 12;

/// A ridge's deepest point this near an end (as a share of its length) is the end vertex's.
const EDGE_END: f64 = 0.05;

/// Points deeper than this below a non-planar ground (m) get their true depth, not the
/// distance to the plane under them.
const DEPTH_CHECK: f64 = 0.002;

/// The ground the robot stands on.
pub trait Ground: Sync {
    /// Height of the surface at `(x, y)` and its unit upward normal there.
    fn height_normal(&self, x: f64, y: f64) -> (f64, DVec3);

    /// Calls `f(id, point)` for the ground's convex vertices within `radius` of `(x, y)` in
    /// increasing `id` (a heightfield's edge and peak samples, and every ridge's ends, where
    /// a ridge's own search stops; a plane has none). Sharp ground
    /// features reach into shapes between the shapes' candidate points; these catch them.
    fn for_each_vertex_near(
        &self,
        _x: f64,
        _y: f64,
        _radius: f64,
        _f: &mut dyn FnMut(usize, DVec3),
    ) {
    }

    /// Calls `f(normal)` once for each distinct face normal of the ground within `radius` of
    /// `(x, y)`, in a fixed order. A shape's deepest point depends on the face it meets: a
    /// wheel resting against a stair's riser presses into the riser with the rim point that
    /// faces it, not with its lowest point. A plane has one normal.
    fn for_each_normal_near(&self, x: f64, y: f64, _radius: f64, f: &mut dyn FnMut(DVec3)) {
        f(self.height_normal(x, y).1)
    }

    /// The highest the ground reaches within the square of half-side `half_side` around
    /// `(x, y)`: a shape whose bounding sphere is above it cannot touch (the plane under a
    /// shape's centre says nothing of the riser beside it). The default knows nothing.
    fn max_height_near(&self, _x: f64, _y: f64, _half_side: f64) -> f64 {
        f64::INFINITY
    }

    /// Calls `f(id, a, b)` for the ground's ridges (edges where the surface folds down on
    /// both sides: a stair's top edge) in the square of half-side `half_side` around
    /// `(x, y)`, in increasing `id`. A ridge crosses a thin shape (a thigh, a wheel's tread)
    /// between the convex vertices at its ends; these catch it. A plane has none.
    fn for_each_edge_near(
        &self,
        _x: f64,
        _y: f64,
        _half_side: f64,
        _f: &mut dyn FnMut(usize, DVec3, DVec3),
    ) {
    }

    /// Whether the ground is one plane (then no point needs a second look-up).
    fn is_planar(&self) -> bool {
        false
    }

    /// For a point `p` below the surface: its true depth as a negative signed distance to the
    /// nearest surface point, and the outward normal there. The plane under a point is a
    /// poor measure near a step's edge, where the nearest way out is sideways through the
    /// riser; a ground made of one plane answers `None` (its plane is exact).
    fn depth(&self, _p: DVec3) -> Option<(f64, DVec3)> {
        None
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
        // Level ground, the common case, without the division (the same value: every
        // term but the offset is zero, and the divisor one).
        if n == DVec3::Z {
            return (self.offset, n);
        }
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

/// Tangent basis for a normal, chosen deterministically.
#[inline]
pub fn tangents(n: DVec3) -> (DVec3, DVec3) {
    let seed = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let t1 = (seed - n * n.dot(seed)).normalize();
    (t1, n.cross(t1))
}

/// The ground's upward direction at a vertex or ridge point `v`: the mean of the normals of
/// the faces around it.
fn ground_up<G: Ground + ?Sized>(ground: &G, v: DVec3) -> DVec3 {
    let mut sum = DVec3::ZERO;
    ground.for_each_normal_near(v.x, v.y, 1e-3, &mut |m| sum += m);
    sum.try_normalize().unwrap_or(DVec3::Z)
}

/// How far a shape must move along the unit direction `dir` (shape frame) for the point
/// `q` inside it to leave it: the ray from `q` along `-dir` to the shape's surface.
pub fn exit_along(shape: &Shape, q: DVec3, dir: DVec3) -> Option<f64> {
    let u = -dir;
    // The ray's exit from a sphere of `radius` centred at `s`.
    let sphere = |s: DVec3, radius: f64| {
        let p = q - s;
        let b = p.dot(u);
        let disc = b * b - (p.length_squared() - radius * radius);
        (disc >= 0.0).then(|| -b + disc.sqrt())
    };
    // The ray's exit from the infinite cylinder of `radius` about the z axis.
    let tube = |radius: f64| {
        let a = u.x * u.x + u.y * u.y;
        if a < 1e-12 {
            return f64::INFINITY;
        }
        let b = q.x * u.x + q.y * u.y;
        let c = q.x * q.x + q.y * q.y - radius * radius;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return f64::INFINITY;
        }
        (-b + disc.sqrt()) / a
    };
    let slab = |x: f64, ux: f64, half: f64| {
        if ux.abs() < 1e-12 {
            f64::INFINITY
        } else {
            (half * ux.signum() - x) / ux
        }
    };
    let t = match *shape {
        Shape::Sphere { radius } => sphere(DVec3::ZERO, radius)?,
        Shape::Box { half } => slab(q.x, u.x, half.x)
            .min(slab(q.y, u.y, half.y))
            .min(slab(q.z, u.z, half.z)),
        Shape::Cylinder {
            radius,
            half_length,
        } => tube(radius).min(slab(q.z, u.z, half_length)),
        Shape::Capsule {
            radius,
            half_length,
        } => {
            let t = tube(radius);
            let z = q.z + t * u.z;
            if t.is_finite() && z.abs() <= half_length {
                t
            } else {
                let end = if t.is_finite() { z } else { u.z };
                sphere(DVec3::new(0.0, 0.0, half_length.copysign(end)), radius)?
            }
        }
    };
    (t.is_finite() && t >= 0.0).then_some(t)
}

/// Least in-plane share of a contact normal at a rim point for the rim's depth along it to
/// be the point's own (60 degrees from the axis, where the cap's six fixed rim points start
/// at about the same tilt).
const RIM_INWARD: f64 = 0.5;

/// A cylinder's rim point: the rim's tangent there, the unit vector from it towards the
/// axis, and its cap after the step.
#[derive(Clone, Copy)]
struct Rim {
    tangent: DVec3,
    inward: DVec3,
    cap_next: DVec3,
    axis_next: DVec3,
    radius: f64,
}

/// A shape end's deepest point `p` along a ground face normal `m`, and the ground under it.
#[derive(Clone, Copy)]
struct Face {
    m: DVec3,
    p: DVec3,
    /// Unit direction from `p` into the shape end (a rim point's [`Rim::inward`]).
    inward: DVec3,
    /// Gap to the ground under the point, and its normal there.
    under: (f64, DVec3),
    /// Above a face of another normal, the point still makes a contact (with that face).
    across_edge: bool,
}

/// The [`Face`] of each of a shape end's deepest points along `normals` (`deepest(m)`: the
/// point and its inward direction, `None` where there is none). A point above a face of another normal `n`
/// makes no contact as a rule: beyond its own face's edge, the deepest point along `n`
/// meets that face and makes the contact. Where that one does not meet its face either, the
/// two faces fold down from a convex edge the shape straddles, and neither point would make
/// a contact until the shape crossed the edge (a KYON ankle cylinder, its rim 0.5 mm above a
/// stair's tread at the nose, went 11 mm into the sloped face below within a step): then
/// the point makes a contact with the face under it.
fn faces_under<G: Ground + ?Sized>(
    ground: &G,
    normals: &[DVec3],
    deepest: impl Fn(DVec3) -> Option<(DVec3, DVec3)>,
    out: &mut [Option<Face>; MAX_NORMALS],
) {
    // Bit k: the point deepest along `normals[k]` meets a face of that normal.
    let mut meets = 0u64;
    for (k, &m) in normals.iter().enumerate() {
        out[k] = deepest(m).map(|(p, inward)| {
            let under = gap_at(ground, p);
            if under.0 < 0.0 || under.1.dot(m) >= 1.0 - 1e-9 {
                meets |= 1 << k;
            }
            Face {
                m,
                p,
                inward,
                under,
                across_edge: false,
            }
        });
    }
    for (k, f) in out[..normals.len()].iter_mut().enumerate() {
        let Some(f) = f.as_mut().filter(|_| meets & (1 << k) == 0) else {
            continue;
        };
        let mut rest = meets;
        f.across_edge = true;
        while rest != 0 {
            let j = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            if normals[j].dot(f.under.1) > 1.0 - 1e-9 {
                f.across_edge = false;
                break;
            }
        }
    }
}

struct Sink<'a> {
    out: &'a mut Vec<Contact>,
    /// How many of `out` each geom holds.
    per_geom: &'a mut [u16],
    /// On a second pass, the first pass's contacts (sorted by geom and feature), which it
    /// keeps (re-aiming those the solved motion takes deeper, [`Sink::offer`]): it adds what
    /// they miss.
    found: &'a [Contact],
    /// This is a second pass.
    second_pass: bool,
    /// Contacts added so far.
    added: usize,
    margin: f64,
    friction: f64,
    /// Look-ahead time: twice the step.
    horizon: f64,
    /// The step (s).
    dt: f64,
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
    /// Adds the contact of a shape point `p`, which the unconstrained step would move to
    /// `p_next`. A rim point passes its [`Rim`]: its normal is kept square to the rim's
    /// tangent, so that a push on a wheel never spins it, and its `p_next` is found here. A
    /// shape's deepest point along a ground face's normal passes its [`Face`]: it makes a
    /// contact where it meets a face of that normal (or is below the surface), and above
    /// another face only across a convex edge ([`faces_under`]).
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn push<G: Ground + ?Sized>(
        &mut self,
        ground: &G,
        body: usize,
        geom: usize,
        feature: usize,
        p: DVec3,
        p_next: DVec3,
        rim: Option<Rim>,
        face: Option<Face>,
    ) {
        // The ground under the point now, and under where it will be after a step: on a
        // heightfield a point sliding over an edge meets the next triangle's plane, which the
        // current one does not know about. The nearer plane makes the contact.
        let (mut gap, mut n) = face.map_or_else(|| gap_at(ground, p), |f| f.under);
        let ahead = p + (self.v + self.w.cross(p - self.origin)) * self.dt;
        let mut fold = None;
        if !self.planar && (ahead.x - p.x).abs() + (ahead.y - p.y).abs() > 1e-9 {
            let (g2, n2) = gap_to_plane_at(ground, p, ahead);
            // A point above its face but below the next face's plane is below a ridge it
            // cannot reach without crossing its own face first: that plane is not in its way.
            if g2 < gap && (g2 >= 0.0 || gap < 0.0) {
                gap = g2;
                n = n2;
            } else if gap >= 0.0 && g2 >= gap && n2.dot(n) < 1.0 - 1e-9 {
                // Nearer its own face, but deeper through the next face's plane after the
                // step: the two fold up (a tread meeting the next stair's rising face), and
                // the point makes a contact with each (a Go2-W thigh's corner 5 mm short of
                // such a fold went 14.6 mm into the rising face within a step).
                let d = ahead - p;
                if g2 + n2.dot(d) < gap + n.dot(d) {
                    fold = Some((g2, n2));
                }
            }
        }
        if !self.planar && gap < -DEPTH_CHECK {
            if let Some((g, n2)) = ground.depth(p) {
                gap = g;
                n = n2;
            }
        }
        // Above a face of another normal, the point is a material point of the shape, not
        // the deepest along that face's normal.
        let (mut own, mut over_other) = (true, false);
        if let Some(f) = face {
            if gap >= 0.0 && n.dot(f.m) < 1.0 - 1e-9 {
                (own, over_other) = (f.across_edge, true);
            }
        }
        if own {
            self.push_along(
                body, geom, feature, p, p_next, ahead, rim, over_other, gap, n,
            );
        }
        if let Some((g2, n2)) = fold {
            self.push_along(
                body,
                geom,
                feature | FOLD,
                p,
                p_next,
                ahead,
                rim,
                true,
                g2,
                n2,
            );
        }
    }

    /// [`Sink::push`]'s contact of `p` with the ground face of normal `n` at `gap`; a
    /// `material` point moves at its velocity now (`ahead`), whatever the rim says.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn push_along(
        &mut self,
        body: usize,
        geom: usize,
        feature: usize,
        p: DVec3,
        mut p_next: DVec3,
        ahead: DVec3,
        rim: Option<Rim>,
        material: bool,
        gap: f64,
        mut n: DVec3,
    ) {
        if let Some(r) = rim {
            let m = n - r.tangent * n.dot(r.tangent);
            let l = m.length();
            if l > 0.5 {
                n = m / l;
            }
            // Where `n` points well into the rim's plane at `p` (square to the rim there,
            // inward), `p` is the rim's deepest point along `n` and stays near it as the
            // rim turns: the gap changes over the step as the rim's depth along `n`. Where
            // the rim nearly faces `n` its deepest point races round the rim as it tilts,
            // and that depth change is not `p`'s: a row at `p` taking it for curvature
            // pushed a Go2-W wheel on rough ground at 15 m/s and, pushing up the rim's rising
            // side, tumbled it faster (600 J gained in a step). There the point moves at its
            // velocity now (the cap's six fixed rim points carry the tilt).
            // The lowest rim point is a place on the rim, not a material point (spin does
            // not move it), so `p_next` is found here whatever the caller passed.
            let inward = n.dot(r.inward);
            let q = n - r.axis_next * n.dot(r.axis_next);
            let lq = q.length();
            p_next = if inward > RIM_INWARD && lq > 1e-9 && !material {
                r.cap_next - q * (r.radius / lq)
            } else {
                ahead
            };
        }
        let advance = n.dot(p_next - p);
        // For a wheel's lowest point, a share of its speed in any direction: an impact
        // elsewhere can whip a swinging wheel into the ground within the step.
        let sideways = || SIDEWAYS * (p_next - p).length();
        if self.clear(gap, advance, rim.is_some().then(sideways)) {
            return;
        }
        let (t1, t2) = tangents(n);
        self.offer(Contact {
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
            advance: Some(advance),
            second_pass: self.second_pass,
        });
    }

    /// A point at `gap` that the step moves by `advance` along the normal is not touching,
    /// and could not touch within two steps at its approach speed (plus `sideways`, m per
    /// step): it makes no contact.
    #[inline(always)]
    fn clear(&self, gap: f64, advance: f64, sideways: Option<f64>) -> bool {
        if gap < self.margin || gap + advance < self.margin {
            return false;
        }
        let mut approach = (-advance).max(0.0);
        if let Some(s) = sideways {
            approach += s;
        }
        let speed = approach / self.dt + self.gravity_dv;
        gap >= self.margin + self.horizon * speed
    }

    /// [`Sink::push`]'s answer for a shape point on a planar ground, without the call: the
    /// point makes no contact. Most of a box's corners are such (the same test, so the same
    /// contacts).
    #[inline(always)]
    fn clear_of_plane<G: Ground + ?Sized>(&self, ground: &G, p: DVec3, p_next: DVec3) -> bool {
        if !self.planar {
            return false;
        }
        let (gap, n) = gap_at(ground, p);
        self.clear(gap, n.dot(p_next - p), None)
    }

    /// Keeps the `keep` contacts of smallest gap among those added from index `start` on
    /// (one shape end's deepest points along the ground normals near it).
    fn keep_deepest(&mut self, start: usize, keep: usize) {
        let n = self.out.len();
        if n <= start + keep {
            return;
        }
        self.out[start..].select_nth_unstable_by(keep, |a, b| a.gap.total_cmp(&b.gap));
        for o in &self.out[start + keep..] {
            self.per_geom[o.geom] -= 1;
        }
        self.out.truncate(start + keep);
        self.added -= n - (start + keep);
    }

    /// Adds `c`, or on a second pass, where the first pass made a contact of the same
    /// point, keeps that one; but if the solved motion takes the point deeper by the margin
    /// than the free step did, along the same normal the kept contact's `advance` becomes
    /// the solved motion's (a Go2-W thigh box whose free step read a stair corner's gap as
    /// opening by 2 mm sank 14 mm onto it within the step), and along another `c` is added
    /// too.
    #[inline]
    fn offer(&mut self, c: Contact) {
        if !self.second_pass {
            self.add(c);
            return;
        }
        let key = (c.geom, c.feature);
        let Ok(i) = self
            .found
            .binary_search_by_key(&key, |f| (f.geom, f.feature))
        else {
            self.add(c);
            return;
        };
        let f = &self.found[i];
        let (Some(a_new), Some(a_old)) = (c.advance, f.advance) else {
            return;
        };
        let deeper = c.gap + a_new < f.gap + a_old - self.margin;
        if !deeper {
            return;
        }
        if c.normal.dot(f.normal) > 0.999 {
            // `out` starts as the first pass's sorted list; only a full list's replacements
            // move its entries.
            if let Some(o) = self.out.get_mut(i).filter(|o| (o.geom, o.feature) == key) {
                o.advance = Some(c.gap + a_new - o.gap);
                o.second_pass = true;
                self.added += 1;
            }
        } else {
            // The solved motion takes the point into another face than the free step did
            // (a Go2-W thigh's corner, swung off a tread, went 14.6 mm into the stair's
            // sloped face within the step): both faces hold it.
            self.add(Contact {
                feature: c.feature | OTHER_FACE,
                ..c
            });
        }
    }

    /// Adds `c`; when the list is full, `c` replaces the least urgent contact if it is more
    /// urgent itself (a robot tangled on rough ground keeps its deepest points, and a wheel
    /// about to hit keeps its place among contacts that merely rest). A geom's last contact
    /// in the list does not give way, and a geom with none there yet always gets one in: a
    /// KYON wheel falling at 7 m/s onto rough ground lost all of its contacts to 32 of the
    /// base's and sank 9.9 mm within two steps.
    #[inline]
    fn add(&mut self, c: Contact) {
        if self.out.len() < MAX_CONTACTS {
            self.per_geom[c.geom] += 1;
            self.out.push(c);
            self.added += 1;
            return;
        }
        let mut victim: Option<(usize, f64)> = None;
        for (k, o) in self.out.iter().enumerate() {
            let u = urgency(o);
            if self.per_geom[o.geom] > 1 && victim.is_none_or(|(_, widest)| u > widest) {
                victim = Some((k, u));
            }
        }
        let Some((k, widest)) = victim else {
            return;
        };
        if self.per_geom[c.geom] == 0 || urgency(&c) < widest {
            self.per_geom[self.out[k].geom] -= 1;
            self.per_geom[c.geom] += 1;
            self.out[k] = c;
            self.added += 1;
        }
    }
}

/// The smaller of a contact's gap now and after the step (its `advance`): which contacts
/// a full list keeps.
#[inline]
fn urgency(c: &Contact) -> f64 {
    c.gap.min(c.gap + c.advance.unwrap_or(0.0))
}

/// Collision stage: body poses (after [`crate::kinematics::fwd_position`]) and predicted
/// poses ([`crate::kinematics::predict_poses`]) => `contacts`; the last step's contacts move
/// to `contacts_prev`.
pub fn collide<G: Ground + ?Sized>(model: &Model, data: &mut Data, ground: &G) {
    std::mem::swap(&mut data.contacts, &mut data.contacts_prev);
    collide_pass(model, data, ground, false);
}

/// A second collision pass of the same step, on poses predicted at the first solve's
/// velocity: the first pass's contacts stay (their `advance` taken along that velocity
/// where it takes them deeper) and also move to `contacts_prev` (warm starting the second
/// solve); the points the new prediction brings near the ground are added. Returns how many
/// contacts were added or re-aimed.
pub fn collide_again<G: Ground + ?Sized>(model: &Model, data: &mut Data, ground: &G) -> usize {
    std::mem::swap(&mut data.contacts, &mut data.contacts_prev);
    data.contacts.clone_from(&data.contacts_prev);
    collide_pass(model, data, ground, true)
}

/// Marks the geoms the first solve moved by the contact margin or more over the step,
/// against the free step (`geom_moved`), and says whether there are any: only they can meet
/// the ground where the first pass's look-ahead did not expect them. Needs `qvel` (the first
/// solve's) and `qvel_free`.
pub fn mark_moved_geoms(model: &Model, data: &mut Data) -> bool {
    let origin = data.xpos[0];
    for b in 0..model.nbody() {
        let mut dv = match model.body_parent[b] {
            WORLD => Motion::ZERO,
            p => data.body_dvel[p],
        };
        let da = model.body_dofadr[b];
        for d in da..da + model.body_joint[b].nv() {
            dv += data.dof_motion_w[d].scale(data.qvel[d] - data.qvel_free[d]);
        }
        data.body_dvel[b] = dv;
    }
    let dt = model.opt.dt;
    let mut any = false;
    for (gi, g) in model.geoms.iter().enumerate() {
        let dv = data.body_dvel[g.body];
        let c = data.xpos[g.body] + data.xrot[g.body] * g.pos;
        // The common frame's linear part is the velocity of the point at `origin`.
        let at_centre = dv.lin + dv.ang.cross(c - origin);
        let moved = dt * (at_centre.length() + dv.ang.length() * g.shape.bounding_radius());
        data.geom_moved[gi] = moved >= model.opt.contact_margin;
        any |= data.geom_moved[gi];
    }
    any
}

/// One collision pass; returns how many contacts it added.
fn collide_pass<G: Ground + ?Sized>(
    model: &Model,
    data: &mut Data,
    ground: &G,
    again: bool,
) -> usize {
    if !again {
        data.contacts.clear();
    }
    data.geom_contacts.iter_mut().for_each(|n| *n = 0);
    for c in &data.contacts {
        data.geom_contacts[c.geom] += 1;
    }
    let dt = model.opt.dt;
    let mut sink = Sink {
        out: &mut data.contacts,
        per_geom: &mut data.geom_contacts,
        found: &data.contacts_prev,
        second_pass: again,
        added: 0,
        margin: model.opt.contact_margin,
        friction: data.friction,
        horizon: 2.0 * dt,
        dt,
        gravity_dv: model.gravity().length() * dt,
        planar: ground.is_planar(),
        w: DVec3::ZERO,
        v: DVec3::ZERO,
        origin: DVec3::ZERO,
    };
    let mut faces = [None; MAX_NORMALS];
    for (gi, g) in model.geoms.iter().enumerate() {
        // A body no dof moves (a fixed base's root link) cannot be pushed out of the ground.
        if model.body_lastdof[g.body] == usize::MAX {
            continue;
        }
        // A second pass looks again only where the first solve moved a shape.
        if again && !data.geom_moved[gi] {
            continue;
        }
        let c = data.xpos[g.body] + data.xrot[g.body] * g.pos;
        sink.w = data.xrot[g.body] * data.cvel[g.body].ang;
        sink.v = data.xrot[g.body] * data.cvel[g.body].lin;
        sink.origin = data.xpos[g.body];
        if again {
            // The first solve's velocity change (common frame: its linear part is the
            // velocity of the point at the root's origin): an impact elsewhere can whip a
            // shape that was slow at the start of the step into the ground within it.
            let dv = data.body_dvel[g.body];
            sink.w += dv.ang;
            sink.v += dv.lin + dv.ang.cross(sink.origin - data.xpos[0]);
        }
        // Cheap rejection: the bounding sphere is clear of the ground even at full speed.
        let radius = g.shape.bounding_radius();
        let reach = sink.margin
            + sink.horizon
                * ((sink.v + sink.w.cross(c - sink.origin)).length()
                    + sink.w.length() * radius
                    + sink.gravity_dv);
        let clear = if sink.planar {
            gap_at(ground, c).0 > radius + reach
        } else {
            c.z - (radius + reach) > ground.max_height_near(c.x, c.y, radius + reach)
        };
        if clear {
            continue;
        }
        let rot: DMat3 = data.xrot[g.body] * g.rot;
        let rot_next: DMat3 = data.xrot_next[g.body] * g.rot;
        let c_next = data.xpos_next[g.body] + data.xrot_next[g.body] * g.pos;
        let b = g.body;
        // The distinct normals of the ground's faces under the shape.
        let mut normals = [DVec3::ZERO; MAX_NORMALS];
        let mut count = 0;
        if !matches!(g.shape, Shape::Box { .. }) {
            ground.for_each_normal_near(c.x, c.y, radius + reach, &mut |m| {
                if count < MAX_NORMALS && !normals[..count].iter().any(|o| o.dot(m) > 1.0 - 1e-9) {
                    normals[count] = m;
                    count += 1;
                }
            });
        }
        let normals = &normals[..count];
        match g.shape {
            Shape::Sphere { radius } => {
                // A sphere's deepest point moves with its centre, whatever its spin.
                let start = sink.out.len();
                faces_under(ground, normals, |m| Some((c - m * radius, m)), &mut faces);
                for face in faces[..normals.len()].iter().flatten() {
                    let (p, f) = (face.p, normal_feature(face.m, 0));
                    sink.push(ground, b, gi, f, p, p + (c_next - c), None, Some(*face));
                }
                sink.keep_deepest(start, NORMAL_KEEP);
            }
            Shape::Capsule {
                radius,
                half_length,
            } => {
                let a = rot.z_axis;
                for (k, s) in [-1.0, 1.0].into_iter().enumerate() {
                    let e = c + a * (s * half_length);
                    let e_next = c_next + rot_next.z_axis * (s * half_length);
                    let start = sink.out.len();
                    faces_under(ground, normals, |m| Some((e - m * radius, m)), &mut faces);
                    for face in faces[..normals.len()].iter().flatten() {
                        let (p, f) = (face.p, normal_feature(face.m, k));
                        sink.push(ground, b, gi, f, p, p + (e_next - e), None, Some(*face));
                    }
                    sink.keep_deepest(start, NORMAL_KEEP);
                }
            }
            Shape::Box { half } => {
                for k in 0..8 {
                    let sx = if k & 1 == 0 { -1.0 } else { 1.0 };
                    let sy = if k & 2 == 0 { -1.0 } else { 1.0 };
                    let sz = if k & 4 == 0 { -1.0 } else { 1.0 };
                    let corner = DVec3::new(sx * half.x, sy * half.y, sz * half.z);
                    let p = c + rot * corner;
                    let p_next = c_next + rot_next * corner;
                    if sink.clear_of_plane(ground, p, p_next) {
                        continue;
                    }
                    sink.push(ground, b, gi, k, p, p_next, None, None);
                }
            }
            Shape::Cylinder {
                radius,
                half_length,
            } => {
                let (a, a_next) = (rot.z_axis, rot_next.z_axis);
                for (k, s) in [-1.0, 1.0].into_iter().enumerate() {
                    let cap = c + a * (s * half_length);
                    let cap_next = c_next + a_next * (s * half_length);
                    let start = sink.out.len();
                    // The rim point deepest along -m; a cap square to m has none (its fixed
                    // rim points below hold it).
                    let deepest = |m: DVec3| {
                        let r = m - a * m.dot(a);
                        let l = r.length();
                        (l >= 1e-9).then(|| (cap - r * (radius / l), r / l))
                    };
                    faces_under(ground, normals, deepest, &mut faces);
                    for face in faces[..normals.len()].iter().flatten() {
                        let p = face.p;
                        let rim = Rim {
                            tangent: a.cross(p - cap) / radius,
                            inward: face.inward,
                            cap_next,
                            axis_next: a_next,
                            radius,
                        };
                        // Where it goes is the rim's to say (`Sink::push`).
                        let f = normal_feature(face.m, k);
                        sink.push(ground, b, gi, f, p, p, Some(rim), Some(*face));
                    }
                    sink.keep_deepest(start, NORMAL_KEEP);
                }
                // A cap faces a ground face: six rim points fixed to the cylinder, so it can
                // rest flat and a wobbling disk keeps constraining the same material points
                // (the deepest point alone would slide around the rim between steps).
                let na = normals.iter().map(|m| m.dot(a)).fold(0.0, |best: f64, x| {
                    if x.abs() > best.abs() {
                        x
                    } else {
                        best
                    }
                });
                if na.abs() > 0.5 {
                    let s = if na > 0.0 { -1.0 } else { 1.0 };
                    for (k, (cos, sin)) in RIM_SIX.into_iter().enumerate() {
                        let local = DVec3::new(radius * cos, radius * sin, s * half_length);
                        let (p, p_next) = (c + rot * local, c_next + rot_next * local);
                        if sink.clear_of_plane(ground, p, p_next) {
                            continue;
                        }
                        sink.push(ground, b, gi, 2 + k, p, p_next, None, None);
                    }
                }
            }
        }
        // Convex ground vertices (edges of boxes and stairs, peaks) and the ridges between
        // them that reach into the shape: the ground pushes the body away from the shape's
        // surface point nearest to them.
        let (rot_t, rot_next_t) = (rot.transpose(), rot_next.transpose());
        let reach_feature = radius + reach;
        // A ground feature point `v` in the shape now and after the unconstrained step: like
        // a shape point, it carries the gap change along the real path, and it is kept if it
        // touches now or then, or could close the gap within two steps.
        let mut feature_contact = |feature: usize, v: DVec3, along: Option<DVec3>| {
            let (q, q_next) = (rot_t * (v - c), rot_next_t * (v - c_next));
            let (mut dist, n_local) = shape_distance(&g.shape, q);
            let mut dist_next = shape_distance(&g.shape, q_next).0;
            if dist < 0.0 && matches!(g.shape, Shape::Box { .. }) {
                // Inside a box, the nearest face after the step can be another one: a box
                // sliding over a stair's corner brings a side nearer while the corner goes
                // deeper through this face, and the row would read that as the gap opening by
                // itself (a thigh sank 18 mm onto a corner so). The row pushes along this
                // face's normal, so the depth through this face, moved with the box, is its
                // measure. Not for curved shapes: their tangent plane leaves the surface as
                // they turn, and over 1000 KYON falls on rough ground that doubled the depth
                // at rest (4.1 -> 8.8 mm).
                let s = q - n_local * dist;
                dist_next = dist_next.min(n_local.dot(q_next - s));
            }
            let mut n = -(rot * n_local);
            // The ground is below its surface: a push from a ground feature must not drive
            // the body into it. A shape pierced deep by a ridge can have its nearest face on
            // the far side (a thin thigh once sank onto a stair's edge that way, its nearest
            // face then the top one); it leaves the ground along the ground's normal there.
            if n.z < 0.9 {
                let up = ground_up(ground, v);
                if n.dot(up) <= 0.0 {
                    if dist >= 0.0 {
                        return;
                    }
                    if let Shape::Box { half } = g.shape {
                        // A box leaves through the nearest of its faces whose push lifts it
                        // off the ground (a thin thigh across a stair's edge: through its
                        // side, not along the ground's normal through its whole width).
                        let mut best: Option<(f64, f64, DVec3)> = None;
                        for axis in 0..3 {
                            for sgn in [-1.0, 1.0] {
                                let push = -(rot.col(axis) * sgn);
                                if push.dot(up) <= 0.0 {
                                    continue;
                                }
                                let exit = half[axis] - sgn * q[axis];
                                if best.is_none_or(|b| exit < b.0) {
                                    let exit_next = half[axis] - sgn * q_next[axis];
                                    best = Some((exit, exit_next, push));
                                }
                            }
                        }
                        let Some((exit, exit_next, push)) = best else {
                            return;
                        };
                        (dist, dist_next, n) = (-exit, -exit_next, push);
                    } else {
                        let Some(t) = exit_along(&g.shape, q, rot_t * up) else {
                            return;
                        };
                        (dist, n) = (-t, up);
                        if dist_next < 0.0 {
                            if let Some(t) = exit_along(&g.shape, q_next, rot_next_t * up) {
                                dist_next = -t;
                            }
                        }
                    }
                }
            }
            // An edge through a cylinder from cap to cap (a wheel across a stair's nose, its
            // axle along the edge): nearest to the edge's deepest point is a cap, but a push
            // along the axis leaves the edge inside the wheel (and flips from cap to cap as
            // the point crosses the mid-plane: a Go2-W wheel sank 10.9 mm so). Square to the
            // edge, away from the wheel's centre, through the tread, is the way out.
            let square_push = match (along, &g.shape) {
                (Some(along), Shape::Cylinder { .. }) if dist < 0.0 && n.dot(along).abs() > 0.5 => {
                    (c - v - along * (c - v).dot(along))
                        .try_normalize()
                        .filter(|push| push.dot(ground_up(ground, v)) > 0.0)
                }
                _ => None,
            };
            if let Some(push) = square_push {
                if let Some(t) = exit_along(&g.shape, q, rot_t * push) {
                    (dist, n) = (-t, push);
                    if dist_next < 0.0 {
                        dist_next = exit_along(&g.shape, q_next, rot_next_t * push)
                            .map_or(dist_next, |t| -t);
                    }
                }
            }
            let approach = (-(sink.v + sink.w.cross(v - sink.origin)).dot(n))
                .max((dist - dist_next) / sink.dt)
                + sink.gravity_dv;
            if dist >= sink.margin
                && dist_next >= sink.margin
                && dist >= sink.margin + sink.horizon * approach.max(0.0)
            {
                return;
            }
            let (t1, t2) = tangents(n);
            sink.offer(Contact {
                body: b,
                geom: gi,
                feature,
                point: v,
                normal: n,
                t1,
                t2,
                gap: dist,
                friction: sink.friction,
                impulse: [0.0; 3],
                advance: Some(dist_next - dist),
                second_pass: sink.second_pass,
            });
        };
        ground.for_each_vertex_near(c.x, c.y, reach_feature, &mut |id, v| {
            feature_contact(VERTEX_FEATURE + id, v, None);
        });
        ground.for_each_edge_near(c.x, c.y, reach_feature, &mut |id, a, e| {
            // The edge's point that will be deepest in (or nearest to) the shape after the
            // step: the signed distance to a convex shape is convex along a line, so a
            // golden-section search finds it. Ends are the vertices' contacts.
            let d = e - a;
            let (a_next, d_next) = (rot_next_t * (a - c_next), rot_next_t * d);
            let t0 = (-a_next.dot(d_next) / d_next.length_squared()).clamp(0.0, 1.0);
            if (a_next + d_next * t0).length() > reach_feature {
                return;
            }
            let dist_at = |t: f64| shape_distance(&g.shape, a_next + d_next * t).0;
            let (mut lo, mut hi) = (0.0, 1.0);
            let mut x1 = hi - GOLDEN * (hi - lo);
            let mut x2 = lo + GOLDEN * (hi - lo);
            let (mut f1, mut f2) = (dist_at(x1), dist_at(x2));
            for _ in 0..EDGE_SEARCH {
                if f1 < f2 {
                    hi = x2;
                    (x2, f2) = (x1, f1);
                    x1 = hi - GOLDEN * (hi - lo);
                    f1 = dist_at(x1);
                } else {
                    lo = x1;
                    (x1, f1) = (x2, f2);
                    x2 = lo + GOLDEN * (hi - lo);
                    f2 = dist_at(x2);
                }
            }
            let t = 0.5 * (lo + hi);
            if (EDGE_END..=1.0 - EDGE_END).contains(&t) {
                feature_contact(EDGE_FEATURE + id, a + d * t, d.try_normalize());
            }
        });
    }
    let added = sink.added;
    // Warm starting matches contacts by (geom, feature) in sorted order.
    data.contacts.sort_unstable_by_key(|c| (c.geom, c.feature));
    added
}

#[cfg(test)]
mod tests {
    use super::*;

    fn contact(geom: usize, feature: usize, gap: f64) -> Contact {
        Contact {
            geom,
            feature,
            gap,
            advance: Some(0.0),
            ..Contact::default()
        }
    }

    /// A full list: a geom with no contact in it gets its point in even when less urgent
    /// than the rest, and keeps that last point against any number of more urgent ones.
    #[test]
    fn a_full_list_keeps_every_geoms_most_urgent_contact() {
        let mut out = Vec::new();
        let mut per_geom = vec![0u16; 3];
        let found = Vec::new();
        let mut sink = Sink {
            out: &mut out,
            per_geom: &mut per_geom,
            found: &found,
            second_pass: false,
            added: 0,
            margin: 1e-3,
            friction: 1.0,
            horizon: 0.01,
            dt: 0.005,
            gravity_dv: 0.05,
            planar: false,
            w: DVec3::ZERO,
            v: DVec3::ZERO,
            origin: DVec3::ZERO,
        };
        // Geom 1 fills the list, 1 to 32 mm deep.
        for k in 0..MAX_CONTACTS {
            sink.add(contact(1, k, -1e-3 * (k + 1) as f64));
        }
        // Geom 0, 5 mm clear: less urgent than all of them, but its only point.
        sink.add(contact(0, 0, 5e-3));
        // Geom 1's least urgent point (1 mm) gave way.
        assert!(sink.out.iter().any(|c| c.geom == 0));
        assert!(!sink.out.iter().any(|c| c.geom == 1 && c.feature == 0));
        // More urgent points of geom 2 replace geom 1's, never geom 0's last.
        for k in 0..2 * MAX_CONTACTS {
            sink.add(contact(2, k, -0.1 - 1e-3 * k as f64));
        }
        assert_eq!(sink.out.len(), MAX_CONTACTS);
        let count = |out: &[Contact], g: usize| out.iter().filter(|c| c.geom == g).count();
        assert_eq!(
            (count(sink.out, 0), count(sink.out, 1), count(sink.out, 2)),
            (1, 1, MAX_CONTACTS - 2)
        );
        // Geom 1 keeps its deepest point; the counts follow the list.
        assert!(sink
            .out
            .iter()
            .any(|c| c.geom == 1 && c.feature == MAX_CONTACTS - 1));
        assert_eq!(sink.per_geom, &[1, 1, MAX_CONTACTS as u16 - 2]);
        // A less urgent second point of geom 0 does not get in.
        sink.add(contact(0, 1, 1e-2));
        assert_eq!(count(sink.out, 0), 1);
    }
}
