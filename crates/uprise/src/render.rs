//! A CPU software rasteriser for what the simulator simulates: the collision shapes of a
//! [`Model`] (boxes, cylinders, spheres, capsules) and the ground (a plane or a terrain
//! heightfield), seen by a camera that follows the robot.
//!
//! One fixed directional light plus ambient light, Lambert (cosine) shading interpolated per
//! vertex, a checker pattern on the ground, a shadow of the robot on the ground (an
//! orthographic shadow map from the light), a z-buffer, and a tiny built-in bitmap font for
//! captions. Frame buffers live in the [`Renderer`] and are reused, so a frame allocates
//! nothing per pixel.
//!
//! Pipeline of [`Renderer::render`]: sky gradient ⇒ shadow map of the robot ⇒ ground (plane
//! by a ray cast per pixel, heightfield as triangles) ⇒ robot triangles. Triangles are
//! transformed to camera space, clipped against the near plane, projected, and filled by
//! edge functions with perspective-correct attributes (interpolated over `1/z`).

use glam::{DMat3, DVec3, Mat3, Vec3};
use uprise_robot::Robot;
use uprise_sim::kinematics::fwd_position;
use uprise_sim::{Data, Model, Shape};
use uprise_task::World;

/// What a pixel shows, in [`Renderer::labels`].
pub const LABEL_SKY: u8 = 0;
/// A ground pixel.
pub const LABEL_GROUND: u8 = 1;
/// A robot pixel.
pub const LABEL_ROBOT: u8 = 2;

/// Unit direction towards the light (world frame): from above, in front of the default
/// camera and to its left, so that tops, sides and fronts get different shades.
const LIGHT: Vec3 = Vec3::new(0.42, -0.36, 0.83);
/// Ambient share of the shading.
const AMBIENT: f32 = 0.38;
/// Diffuse share of the shading.
const DIFFUSE: f32 = 0.62;
/// Side of the ground's checker squares (m).
const CHECKER: f32 = 0.5;
/// Near clipping distance (m).
const NEAR: f32 = 0.03;
/// Shadow-map resolution (texels per side).
const SHADOW_RES: usize = 256;

/// A pinhole camera looking from `eye` at `target`, world z up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Eye position (world, m).
    pub eye: Vec3,
    /// Point looked at (world, m).
    pub target: Vec3,
    /// Vertical field of view (rad).
    pub fov_y: f32,
}

impl Camera {
    /// The follow camera: it looks at the robot's base from a fixed direction (from the
    /// robot's front left at the default heading, 20 degrees above the horizon), from
    /// `4 extent` away, so that the world's axes stay put on screen and a turning robot is
    /// seen turning. The target sits above the ground under the base at half the standing
    /// height, or half a standing height below the base when that is higher: a standing or
    /// lying robot is centred, a dropped one stays in view with the ground under it.
    pub fn follow(base: DVec3, ground_height: f64, standing_height: f64, extent: f64) -> Camera {
        let h = (base.z - ground_height - 0.5 * standing_height).max(0.5 * standing_height);
        let target = Vec3::new(base.x as f32, base.y as f32, (ground_height + h) as f32);
        let (az, el) = (-62f32.to_radians(), 20f32.to_radians());
        let dist = 4.0 * extent as f32;
        let dir = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        Camera {
            eye: target + dist * dir,
            target,
            fov_y: 45f32.to_radians(),
        }
    }

    /// Camera basis `(right, up, forward)`.
    fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let f = (self.target - self.eye).normalize();
        let r = f.cross(Vec3::Z).normalize_or(Vec3::X);
        let u = r.cross(f);
        (r, u, f)
    }
}

/// Radius of a sphere about the base origin that holds every collision shape in the
/// default standing pose (m): the scale of the camera distance.
pub fn robot_extent(robot: &Robot) -> f64 {
    let model = &robot.model;
    let mut data = Data::new(model);
    data.qpos.copy_from_slice(&robot.standing_qpos());
    fwd_position(model, &mut data);
    let base = data.xpos[robot.base_body];
    model
        .geoms
        .iter()
        .map(|g| {
            let c = data.xpos[g.body] + data.xrot[g.body] * g.pos;
            (c - base).length() + g.shape.bounding_radius()
        })
        .fold(0.1, f64::max)
}

/// Colour of every collision geom of `robot`: the base orange; wheels (short wide cylinders)
/// near-black with lighter spokes; left legs a cool grey, right legs a warm grey (so left
/// and right, and so the robot's orientation, read at a glance).
pub fn robot_colors(robot: &Robot) -> Vec<Vec3> {
    let model = &robot.model;
    let mut data = Data::new(model);
    data.qpos.copy_from_slice(&robot.standing_qpos());
    fwd_position(model, &mut data);
    let base = data.xpos[robot.base_body];
    let base_rot = data.xrot[robot.base_body];
    model
        .geoms
        .iter()
        .map(|g| {
            if g.body == robot.base_body {
                return Vec3::new(0.93, 0.52, 0.16);
            }
            if is_wheel(&g.shape) {
                return Vec3::new(0.13, 0.13, 0.15);
            }
            let local = base_rot.transpose() * (data.xpos[g.body] - base);
            if local.y > 0.0 {
                Vec3::new(0.70, 0.77, 0.88)
            } else {
                Vec3::new(0.88, 0.84, 0.78)
            }
        })
        .collect()
}

/// A short cylinder at least 5 cm in radius: drawn as a tyre with spokes.
fn is_wheel(shape: &Shape) -> bool {
    matches!(*shape, Shape::Cylinder { radius, half_length } if radius >= 0.05 && 2.0 * half_length <= radius)
}

/// A triangle mesh in a geom's frame; each vertex has a normal, each triangle a colour.
struct Mesh {
    pos: Vec<Vec3>,
    nrm: Vec<Vec3>,
    tris: Vec<[u32; 3]>,
    color: Vec<Vec3>,
}

impl Mesh {
    fn new() -> Mesh {
        Mesh {
            pos: Vec::new(),
            nrm: Vec::new(),
            tris: Vec::new(),
            color: Vec::new(),
        }
    }

    fn vertex(&mut self, p: Vec3, n: Vec3) -> u32 {
        self.pos.push(p);
        self.nrm.push(n);
        (self.pos.len() - 1) as u32
    }

    fn tri(&mut self, a: u32, b: u32, c: u32, color: Vec3) {
        self.tris.push([a, b, c]);
        self.color.push(color);
    }

    /// The mesh of `shape` in colour `color`.
    fn of_shape(shape: &Shape, color: Vec3) -> Mesh {
        let mut m = Mesh::new();
        match *shape {
            Shape::Box { half } => {
                let h = half.as_vec3();
                for axis in 0..3 {
                    for sign in [-1.0f32, 1.0] {
                        let n = Vec3::AXES[axis] * sign;
                        let (u, v) = (Vec3::AXES[(axis + 1) % 3], Vec3::AXES[(axis + 2) % 3]);
                        let corner = |a: f32, b: f32| (n + a * u + b * v) * h;
                        let i = [
                            m.vertex(corner(-1.0, -1.0), n),
                            m.vertex(corner(1.0, -1.0), n),
                            m.vertex(corner(1.0, 1.0), n),
                            m.vertex(corner(-1.0, 1.0), n),
                        ];
                        m.tri(i[0], i[1], i[2], color);
                        m.tri(i[0], i[2], i[3], color);
                    }
                }
            }
            Shape::Cylinder {
                radius,
                half_length,
            } => {
                let (r, h) = (radius as f32, half_length as f32);
                let n = 24;
                let spokes = is_wheel(shape);
                let ring = |k: usize| {
                    let a = k as f32 / n as f32 * std::f32::consts::TAU;
                    Vec3::new(a.cos(), a.sin(), 0.0)
                };
                let side: Vec<[u32; 2]> = (0..n)
                    .map(|k| {
                        let d = ring(k);
                        [
                            m.vertex(d * r - Vec3::Z * h, d),
                            m.vertex(d * r + Vec3::Z * h, d),
                        ]
                    })
                    .collect();
                for k in 0..n {
                    let (a, b) = (side[k], side[(k + 1) % n]);
                    m.tri(a[0], b[0], b[1], color);
                    m.tri(a[0], b[1], a[1], color);
                }
                for s in [-1.0f32, 1.0] {
                    let nz = Vec3::Z * s;
                    let c = m.vertex(nz * h, nz);
                    let rim: Vec<u32> =
                        (0..n).map(|k| m.vertex(ring(k) * r + nz * h, nz)).collect();
                    for k in 0..n {
                        // Alternate sectors of a wheel are lighter: the spokes show it turn.
                        let col = if spokes && (k / 3) % 2 == 0 {
                            color * 0.4 + Vec3::splat(0.35)
                        } else {
                            color
                        };
                        m.tri(c, rim[k], rim[(k + 1) % n], col);
                    }
                }
            }
            Shape::Sphere { radius } => sphere_like(&mut m, radius as f32, 0.0, color),
            Shape::Capsule {
                radius,
                half_length,
            } => sphere_like(&mut m, radius as f32, half_length as f32, color),
        }
        m
    }
}

/// A latitude-longitude sphere of radius `r` whose upper half is raised by `h` and lower half
/// lowered by `h` (a capsule; `h = 0`: a sphere).
fn sphere_like(m: &mut Mesh, r: f32, h: f32, color: Vec3) {
    let (stacks, slices) = (10usize, 18usize);
    // Rings from the south pole to the north pole; the equator twice for a capsule.
    let mut rings: Vec<(f32, f32)> = Vec::new(); // (latitude, z offset)
    for k in 0..=stacks {
        let lat = -std::f32::consts::FRAC_PI_2 + k as f32 / stacks as f32 * std::f32::consts::PI;
        if 2 * k == stacks && h > 0.0 {
            rings.push((lat, -h));
            rings.push((lat, h));
        } else {
            rings.push((lat, if 2 * k < stacks { -h } else { h }));
        }
    }
    let ids: Vec<Vec<u32>> = rings
        .iter()
        .map(|&(lat, dz)| {
            (0..slices)
                .map(|s| {
                    let lon = s as f32 / slices as f32 * std::f32::consts::TAU;
                    let n = Vec3::new(lat.cos() * lon.cos(), lat.cos() * lon.sin(), lat.sin());
                    m.vertex(n * r + Vec3::Z * dz, n)
                })
                .collect()
        })
        .collect();
    for w in ids.windows(2) {
        for s in 0..slices {
            let t = (s + 1) % slices;
            m.tri(w[0][s], w[0][t], w[1][t], color);
            m.tri(w[0][s], w[1][t], w[1][s], color);
        }
    }
}

/// A vertex after the camera transform: camera-space position and three attributes.
#[derive(Clone, Copy, Debug, Default)]
struct ClipVert {
    /// Camera space: x right, y up, z forward (m).
    c: Vec3,
    /// Attributes (robot: shade; ground: world position).
    a: Vec3,
}

/// Clips triangle `t` against `z >= NEAR`; writes 0, 3 or 4 vertices (a fan) into `out`.
fn clip_near(t: &[ClipVert; 3], out: &mut [ClipVert; 4]) -> usize {
    let mut n = 0;
    for i in 0..3 {
        let (p, q) = (t[i], t[(i + 1) % 3]);
        let (pin, qin) = (p.c.z >= NEAR, q.c.z >= NEAR);
        if pin {
            out[n] = p;
            n += 1;
        }
        if pin != qin {
            let s = (NEAR - p.c.z) / (q.c.z - p.c.z);
            out[n] = ClipVert {
                c: p.c.lerp(q.c, s),
                a: p.a.lerp(q.a, s),
            };
            n += 1;
        }
    }
    n
}

/// Fills the triangle `(x, y, w)` x3 in a `width x height` buffer: calls `f(pixel, b0, b1,
/// b2)` at every pixel centre inside, with the screen-space barycentric weights.
#[inline(always)]
fn raster<F: FnMut(usize, f32, f32, f32)>(width: usize, height: usize, p: [Vec3; 3], mut f: F) {
    let area = (p[1].x - p[0].x) * (p[2].y - p[0].y) - (p[2].x - p[0].x) * (p[1].y - p[0].y);
    if area.abs() < 1e-12 || !area.is_finite() {
        return;
    }
    let xmin = p[0].x.min(p[1].x).min(p[2].x).floor().max(0.0) as usize;
    let ymin = p[0].y.min(p[1].y).min(p[2].y).floor().max(0.0) as usize;
    let xmax = (p[0].x.max(p[1].x).max(p[2].x).ceil() as isize).min(width as isize - 1);
    let ymax = (p[0].y.max(p[1].y).max(p[2].y).ceil() as isize).min(height as isize - 1);
    if xmax < 0 || ymax < 0 || xmin >= width || ymin >= height {
        return;
    }
    let inv = 1.0 / area;
    // Edge function of the edge opposite vertex i: e_i(x, y) = a x + b y + c, scaled so
    // that it is vertex i's barycentric weight.
    let edge = |i: usize| {
        let (u, v) = (p[(i + 1) % 3], p[(i + 2) % 3]);
        let a = (u.y - v.y) * inv;
        let b = (v.x - u.x) * inv;
        let c = (u.x * v.y - v.x * u.y) * inv;
        (a, b, c)
    };
    let e = [edge(0), edge(1), edge(2)];
    for y in ymin..=ymax as usize {
        let py = y as f32 + 0.5;
        let px0 = xmin as f32 + 0.5;
        let mut w = [0.0f32; 3];
        for i in 0..3 {
            w[i] = e[i].0 * px0 + e[i].1 * py + e[i].2;
        }
        let row = y * width;
        for x in xmin..=xmax as usize {
            if w[0] >= 0.0 && w[1] >= 0.0 && w[2] >= 0.0 {
                f(row + x, w[0], w[1], w[2]);
            }
            w[0] += e[0].0;
            w[1] += e[1].0;
            w[2] += e[2].0;
        }
    }
}

/// Shading factor of a surface with unit normal `n` (world): ambient (a little brighter on
/// faces that look up) plus Lambert.
#[inline]
fn shade(n: Vec3) -> f32 {
    AMBIENT * (0.8 + 0.2 * n.z) + DIFFUSE * n.dot(LIGHT).max(0.0)
}

#[inline]
fn to_u8(c: Vec3) -> [u8; 3] {
    let c = c.clamp(Vec3::ZERO, Vec3::ONE) * 255.0 + 0.5;
    [c.x as u8, c.y as u8, c.z as u8]
}

/// Sky colour at the horizon (also the distance fog's colour).
const HORIZON: Vec3 = Vec3::new(0.86, 0.90, 0.95);
/// Sky colour overhead.
const ZENITH: Vec3 = Vec3::new(0.42, 0.60, 0.85);

/// Orthographic depth map of the robot seen from the light.
struct ShadowMap {
    /// World point at the map centre.
    center: Vec3,
    /// Half side (m).
    half: f32,
    /// Map axes in the world.
    u: Vec3,
    v: Vec3,
    /// Largest `dot(p, LIGHT)` of the robot over each texel (nearest to the light).
    depth: Vec<f32>,
}

impl ShadowMap {
    /// Whether world point `p` on the ground lies in the robot's shadow.
    #[inline]
    fn shadowed(&self, p: Vec3) -> bool {
        let d = p - self.center;
        let s = SHADOW_RES as f32 / (2.0 * self.half);
        let x = (d.dot(self.u) + self.half) * s;
        let y = (d.dot(self.v) + self.half) * s;
        if x < 0.0 || y < 0.0 || x >= SHADOW_RES as f32 || y >= SHADOW_RES as f32 {
            return false;
        }
        self.depth[y as usize * SHADOW_RES + x as usize] > p.dot(LIGHT) + 0.01
    }
}

/// Draws frames of one model; owns the frame buffers (reused between frames).
pub struct Renderer {
    /// Image width (pixels).
    pub width: usize,
    /// Image height (pixels).
    pub height: usize,
    /// The last frame, RGB rows top to bottom, `[height * width * 3]`.
    pub rgb: Vec<u8>,
    /// What each pixel of the last frame shows ([`LABEL_SKY`], [`LABEL_GROUND`],
    /// [`LABEL_ROBOT`]), `[height * width]`.
    pub labels: Vec<u8>,
    /// `1 / depth` of each pixel (0: sky), `[height * width]`.
    inv_depth: Vec<f32>,
    /// One mesh per model geom, with the geom's body.
    meshes: Vec<(usize, Mesh)>,
    /// Geom frames in the body frames.
    geom_pose: Vec<(Mat3, Vec3)>,
    /// Scratch: camera-space vertices of one geom with their shade.
    scratch: Vec<ClipVert>,
    /// Scratch: heightfield vertices in camera space.
    ground_scratch: Vec<ClipVert>,
    shadow: ShadowMap,
    /// Robot extent (m), for the shadow map's size.
    extent: f32,
}

impl Renderer {
    /// A renderer of `model`'s collision geoms, coloured by `colors` (one per geom), at
    /// `width x height` pixels; `extent` is [`robot_extent`].
    pub fn new(model: &Model, colors: &[Vec3], extent: f64, width: usize, height: usize) -> Self {
        assert_eq!(colors.len(), model.geoms.len(), "one colour per geom");
        let meshes = model
            .geoms
            .iter()
            .zip(colors)
            .map(|(g, &c)| (g.body, Mesh::of_shape(&g.shape, c)))
            .collect();
        let geom_pose = model
            .geoms
            .iter()
            .map(|g| (g.rot.as_mat3(), g.pos.as_vec3()))
            .collect();
        let u = LIGHT.cross(Vec3::Z).normalize();
        Renderer {
            width,
            height,
            rgb: vec![0; width * height * 3],
            labels: vec![0; width * height],
            inv_depth: vec![0.0; width * height],
            meshes,
            geom_pose,
            scratch: Vec::new(),
            ground_scratch: Vec::new(),
            shadow: ShadowMap {
                center: Vec3::ZERO,
                half: 1.0,
                u,
                v: LIGHT.cross(u),
                depth: vec![f32::NEG_INFINITY; SHADOW_RES * SHADOW_RES],
            },
            extent: extent as f32,
        }
    }

    /// The renderer for `robot` with [`robot_colors`] and [`robot_extent`].
    pub fn for_robot(robot: &Robot, width: usize, height: usize) -> Renderer {
        Renderer::new(
            &robot.model,
            &robot_colors(robot),
            robot_extent(robot),
            width,
            height,
        )
    }

    /// Renders the bodies at world poses `xpos`, `xrot` (`[nbody]`, as
    /// [`uprise_sim::kinematics::fwd_position`] leaves them) on `world` from `cam` into
    /// [`Renderer::rgb`] and [`Renderer::labels`].
    pub fn render(&mut self, xpos: &[DVec3], xrot: &[DMat3], world: &World, cam: &Camera) {
        let (w, h) = (self.width, self.height);
        let (r, u, f) = cam.basis();
        let fy = 0.5 * h as f32 / (0.5 * cam.fov_y).tan();
        let (cx, cy) = (0.5 * w as f32, 0.5 * h as f32);
        let view = Mat3::from_cols(r, u, f).transpose();
        let to_cam = |p: Vec3| view * (p - cam.eye);
        let project = |c: Vec3| Vec3::new(cx + fy * c.x / c.z, cy - fy * c.y / c.z, 1.0 / c.z);

        // --- sky ----------------------------------------------------------------------------
        for y in 0..h {
            // Elevation of the ray through this row's centre column.
            let d = f - u * ((y as f32 + 0.5 - cy) / fy);
            let s = (d.z / d.length()).clamp(0.0, 1.0).powf(0.6);
            let c = to_u8(HORIZON.lerp(ZENITH, s));
            for x in 0..w {
                self.rgb[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&c);
            }
        }
        self.labels.fill(LABEL_SKY);
        self.inv_depth.fill(0.0);

        // --- shadow map of the robot ----------------------------------------------------------
        let base = xpos.first().copied().unwrap_or_default().as_vec3();
        self.shadow.center = base;
        self.shadow.half = 2.0 * self.extent + 0.3;
        self.shadow.depth.fill(f32::NEG_INFINITY);
        {
            let sm = &mut self.shadow;
            let s = SHADOW_RES as f32 / (2.0 * sm.half);
            for ((body, mesh), &(grot, gpos)) in self.meshes.iter().zip(&self.geom_pose) {
                let brot = xrot[*body].as_mat3();
                let rot = brot * grot;
                let pos = xpos[*body].as_vec3() + brot * gpos;
                self.scratch.clear();
                for &p in &mesh.pos {
                    let wp = rot * p + pos - sm.center;
                    let c = Vec3::new(
                        (wp.dot(sm.u) + sm.half) * s,
                        (wp.dot(sm.v) + sm.half) * s,
                        (wp + sm.center).dot(LIGHT),
                    );
                    self.scratch.push(ClipVert { c, a: Vec3::ZERO });
                }
                let depth = &mut sm.depth;
                for t in &mesh.tris {
                    let p = [
                        self.scratch[t[0] as usize].c,
                        self.scratch[t[1] as usize].c,
                        self.scratch[t[2] as usize].c,
                    ];
                    raster(SHADOW_RES, SHADOW_RES, p, |i, b0, b1, b2| {
                        let z = b0 * p[0].z + b1 * p[1].z + b2 * p[2].z;
                        if z > depth[i] {
                            depth[i] = z;
                        }
                    });
                }
            }
        }

        // --- ground ---------------------------------------------------------------------------
        let ground_color = |p: Vec3, n: Vec3, dist: f32, shadow: &ShadowMap| -> [u8; 3] {
            let cell = (p.x / CHECKER).floor() as i64 + (p.y / CHECKER).floor() as i64;
            let checker = if cell & 1 == 0 { 1.0 } else { 0.0 };
            // Checker contrast fades with distance, before it would alias.
            let fade = ((dist - 6.0) / 14.0).clamp(0.0, 1.0);
            let light = Vec3::new(0.80, 0.78, 0.72);
            let dark = Vec3::new(0.60, 0.58, 0.54);
            let base = dark.lerp(light, checker + (0.5 - checker) * fade);
            let lit = if shadow.shadowed(p) {
                AMBIENT * (0.8 + 0.2 * n.z)
            } else {
                shade(n)
            };
            let fog = 1.0 - (-dist / 40.0).exp();
            to_u8((base * lit).lerp(HORIZON, fog))
        };
        // A plane (flat world), or the flat continuation outside a heightfield.
        let (plane_n, plane_off, grid) = match world {
            World::Flat(p) => (p.normal.as_vec3(), p.offset as f32, None),
            World::Terrain(t) => {
                let hf = &t.field;
                let mut sum = 0.0;
                let mut cnt = 0.0;
                for i in 0..hf.nx {
                    sum += hf.sample(i as isize, 0) + hf.sample(i as isize, hf.ny as isize - 1);
                    cnt += 2.0;
                }
                let x1 = hf.x0 + (hf.nx - 1) as f64 * hf.spacing;
                let y1 = hf.y0 + (hf.ny - 1) as f64 * hf.spacing;
                (
                    Vec3::Z,
                    (sum / cnt) as f32,
                    Some((hf.x0 as f32, hf.y0 as f32, x1 as f32, y1 as f32)),
                )
            }
        };
        let n_eye = plane_n.dot(cam.eye);
        for y in 0..h {
            let dy = (y as f32 + 0.5 - cy) / fy;
            for x in 0..w {
                let dx = (x as f32 + 0.5 - cx) / fy;
                let d = f + r * dx - u * dy;
                let nd = plane_n.dot(d);
                if nd.abs() < 1e-9 {
                    continue;
                }
                // Depth along the view axis (d has unit forward component).
                let t = (plane_off - n_eye) / nd;
                if t <= NEAR {
                    continue;
                }
                let p = cam.eye + d * t;
                if let Some((x0, y0, x1, y1)) = grid {
                    if p.x >= x0 && p.x <= x1 && p.y >= y0 && p.y <= y1 {
                        continue;
                    }
                }
                let i = y * w + x;
                self.inv_depth[i] = 1.0 / t;
                self.labels[i] = LABEL_GROUND;
                let c = ground_color(p, plane_n, t * d.length(), &self.shadow);
                self.rgb[3 * i..3 * i + 3].copy_from_slice(&c);
            }
        }
        if let World::Terrain(t) = world {
            let hf = &t.field;
            // Grid window around the camera target.
            let reach = 12.0;
            let sp = hf.spacing as f32;
            let to_i = |v: f32, v0: f32, n: usize| ((v - v0) / sp).clamp(0.0, (n - 1) as f32);
            let i0 = to_i(cam.target.x - reach, hf.x0 as f32, hf.nx).floor() as usize;
            let i1 = to_i(cam.target.x + reach, hf.x0 as f32, hf.nx).ceil() as usize;
            let j0 = to_i(cam.target.y - reach, hf.y0 as f32, hf.ny).floor() as usize;
            let j1 = to_i(cam.target.y + reach, hf.y0 as f32, hf.ny).ceil() as usize;
            let cols = i1 - i0 + 1;
            self.ground_scratch.clear();
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let p = Vec3::new(
                        hf.x0 as f32 + i as f32 * sp,
                        hf.y0 as f32 + j as f32 * sp,
                        hf.heights()[j * hf.nx + i] as f32,
                    );
                    self.ground_scratch.push(ClipVert { c: to_cam(p), a: p });
                }
            }
            let mut clipped = [ClipVert::default(); 4];
            for j in 0..j1 - j0 {
                for i in 0..i1 - i0 {
                    let v = |di: usize, dj: usize| self.ground_scratch[(j + dj) * cols + i + di];
                    // The simulator's split: (00, 10, 11) and (00, 11, 01).
                    for tri in [[v(0, 0), v(1, 0), v(1, 1)], [v(0, 0), v(1, 1), v(0, 1)]] {
                        if tri.iter().all(|c| c.c.z < NEAR) {
                            continue;
                        }
                        let n = (tri[1].a - tri[0].a)
                            .cross(tri[2].a - tri[0].a)
                            .normalize_or(Vec3::Z);
                        let k = clip_near(&tri, &mut clipped);
                        for fan in 1..k.saturating_sub(1) {
                            let q = [clipped[0], clipped[fan], clipped[fan + 1]];
                            let s = q.map(|v| project(v.c));
                            let (depth, labels, rgb, shadow) = (
                                &mut self.inv_depth,
                                &mut self.labels,
                                &mut self.rgb,
                                &self.shadow,
                            );
                            raster(w, h, s, |i, b0, b1, b2| {
                                let iz = b0 * s[0].z + b1 * s[1].z + b2 * s[2].z;
                                if iz <= depth[i] {
                                    return;
                                }
                                depth[i] = iz;
                                labels[i] = LABEL_GROUND;
                                let p = (q[0].a * (b0 * s[0].z)
                                    + q[1].a * (b1 * s[1].z)
                                    + q[2].a * (b2 * s[2].z))
                                    / iz;
                                let c = ground_color(p, n, (p - cam.eye).length(), shadow);
                                rgb[3 * i..3 * i + 3].copy_from_slice(&c);
                            });
                        }
                    }
                }
            }
        }

        // --- robot ----------------------------------------------------------------------------
        let mut clipped = [ClipVert::default(); 4];
        for ((body, mesh), &(grot, gpos)) in self.meshes.iter().zip(&self.geom_pose) {
            let brot = xrot[*body].as_mat3();
            let rot = brot * grot;
            let pos = xpos[*body].as_vec3() + brot * gpos;
            self.scratch.clear();
            for (&p, &n) in mesh.pos.iter().zip(&mesh.nrm) {
                let c = to_cam(rot * p + pos);
                let s = shade((rot * n).normalize_or(Vec3::Z));
                self.scratch.push(ClipVert {
                    c,
                    a: Vec3::splat(s),
                });
            }
            for (t, &col) in mesh.tris.iter().zip(&mesh.color) {
                let tri = [
                    self.scratch[t[0] as usize],
                    self.scratch[t[1] as usize],
                    self.scratch[t[2] as usize],
                ];
                if tri.iter().all(|c| c.c.z < NEAR) {
                    continue;
                }
                let k = clip_near(&tri, &mut clipped);
                for fan in 1..k.saturating_sub(1) {
                    let q = [clipped[0], clipped[fan], clipped[fan + 1]];
                    let s = q.map(|v| project(v.c));
                    let (depth, labels, rgb) =
                        (&mut self.inv_depth, &mut self.labels, &mut self.rgb);
                    raster(w, h, s, |i, b0, b1, b2| {
                        let iz = b0 * s[0].z + b1 * s[1].z + b2 * s[2].z;
                        if iz <= depth[i] {
                            return;
                        }
                        depth[i] = iz;
                        labels[i] = LABEL_ROBOT;
                        let l = (q[0].a.x * (b0 * s[0].z)
                            + q[1].a.x * (b1 * s[1].z)
                            + q[2].a.x * (b2 * s[2].z))
                            / iz;
                        rgb[3 * i..3 * i + 3].copy_from_slice(&to_u8(col * l));
                    });
                }
            }
        }
    }
}

/// Halves an RGB image in each direction by averaging 2x2 blocks (the cheap anti-aliasing
/// of the GIF and filmstrip frames); `width` and `height` must be even.
pub fn downsample2(rgb: &[u8], width: usize, height: usize, out: &mut Vec<u8>) {
    let (w2, h2) = (width / 2, height / 2);
    out.clear();
    out.resize(w2 * h2 * 3, 0);
    for y in 0..h2 {
        for x in 0..w2 {
            for c in 0..3 {
                let at =
                    |dx: usize, dy: usize| rgb[3 * ((2 * y + dy) * width + 2 * x + dx) + c] as u32;
                out[3 * (y * w2 + x) + c] =
                    ((at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1) + 2) / 4) as u8;
            }
        }
    }
}

// --- the bitmap font ------------------------------------------------------------------------

/// 5x7 glyphs (HD44780-style), rows top to bottom, bit 4 the leftmost column.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        ' ' => [0; 7],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        // Anything else: a question mark.
        _ => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04],
    }
}

/// Width in pixels of `text` drawn at `scale` (6 columns per character, the last blank
/// column dropped).
pub fn text_width(text: &str, scale: usize) -> usize {
    (6 * text.chars().count()).saturating_sub(1) * scale
}

/// Draws `text` (case-insensitive) into an RGB image at `(x, y)` (top left), each font
/// pixel a `scale x scale` block; clipped at the image border.
#[allow(clippy::too_many_arguments)]
pub fn draw_text(
    rgb: &mut [u8],
    width: usize,
    height: usize,
    x: usize,
    y: usize,
    text: &str,
    scale: usize,
    color: [u8; 3],
) {
    for (k, ch) in text.chars().enumerate() {
        let g = glyph(ch);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) == 0 {
                    continue;
                }
                for sy in 0..scale {
                    for sx in 0..scale {
                        let px = x + (6 * k + col) * scale + sx;
                        let py = y + row * scale + sy;
                        if px < width && py < height {
                            rgb[3 * (py * width + px)..3 * (py * width + px) + 3]
                                .copy_from_slice(&color);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;
    use uprise_robot::WheelMode;
    use uprise_sim::model::{set_free_pose, Options};
    use uprise_sim::{Plane, Terrain, TerrainConfig, TerrainKind};

    fn go2w() -> Robot {
        Robot::load("go2w", WheelMode::Active, Options::default()).unwrap()
    }

    /// Poses of `robot` at configuration `qpos`.
    fn poses(robot: &Robot, qpos: &[f64]) -> Data {
        let mut d = Data::new(&robot.model);
        d.qpos.copy_from_slice(qpos);
        fwd_position(&robot.model, &mut d);
        d
    }

    /// Bounding box `(x0, y0, x1, y1)` and count of the pixels labelled `label`.
    fn bbox(r: &Renderer, label: u8) -> (usize, usize, usize, usize, usize) {
        let (mut x0, mut y0, mut x1, mut y1, mut n) = (usize::MAX, usize::MAX, 0, 0, 0);
        for y in 0..r.height {
            for x in 0..r.width {
                if r.labels[y * r.width + x] == label {
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x);
                    y1 = y1.max(y);
                    n += 1;
                }
            }
        }
        (x0, y0, x1, y1, n)
    }

    fn render_at(r: &mut Renderer, robot: &Robot, world: &World, qpos: &[f64]) {
        let d = poses(robot, qpos);
        let base = d.xpos[robot.base_body];
        let cam = Camera::follow(
            base,
            0.0,
            robot.settings.standing_height,
            robot_extent(robot),
        );
        r.render(&d.xpos, &d.xrot, world, &cam);
    }

    #[test]
    fn standing_robot_is_centred_upright_and_not_blank() {
        let robot = go2w();
        let world = World::Flat(Plane::flat());
        let mut r = Renderer::for_robot(&robot, 640, 480);
        render_at(&mut r, &robot, &world, &robot.standing_qpos());
        let extent = robot_extent(&robot);
        println!(
            "extent {extent:.3} m, camera distance {:.2} m",
            4.0 * extent
        );
        assert!(extent > 0.3 && extent < 1.0, "{extent}");
        let (x0, y0, x1, y1, n) = bbox(&r, LABEL_ROBOT);
        let total = (r.width * r.height) as f64;
        let frac = n as f64 / total;
        let sky = bbox(&r, LABEL_SKY).4 as f64 / total;
        let ground = bbox(&r, LABEL_GROUND).4 as f64 / total;
        println!(
            "standing: robot {:.1}% of pixels, bbox x {x0}..{x1} y {y0}..{y1}; sky {:.1}%, ground {:.1}%",
            100.0 * frac,
            100.0 * sky,
            100.0 * ground
        );
        // Not blank: all three kinds of pixel, the robot a sizeable part of the frame.
        assert!(frac > 0.03 && frac < 0.5, "robot covers {frac}");
        assert!(sky > 0.05 && ground > 0.2, "sky {sky}, ground {ground}");
        // Centred: the box centre within 10% of the image centre.
        let (cx, cy) = ((x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0);
        assert!((cx - 320.0).abs() < 64.0, "centre x {cx}");
        assert!((cy - 240.0).abs() < 48.0, "centre y {cy}");
        // Where it should be: the screen box of every mesh vertex, projected here without
        // the rasteriser, matches the robot pixels' box to within a pixel and a half.
        let d = poses(&robot, &robot.standing_qpos());
        let base = d.xpos[robot.base_body];
        let cam = Camera::follow(base, 0.0, robot.settings.standing_height, extent);
        let (right, up, fwd) = cam.basis();
        let fy = 240.0 / (0.5 * cam.fov_y).tan();
        let (mut px0, mut py0, mut px1, mut py1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for ((body, mesh), &(grot, gpos)) in r.meshes.iter().zip(&r.geom_pose) {
            let brot = d.xrot[*body].as_mat3();
            let pos = d.xpos[*body].as_vec3() + brot * gpos;
            for &v in &mesh.pos {
                let c = brot * grot * v + pos - cam.eye;
                let (x, y, z) = (c.dot(right), c.dot(up), c.dot(fwd));
                let (sx, sy) = (320.0 + fy * x / z, 240.0 - fy * y / z);
                (px0, py0, px1, py1) = (px0.min(sx), py0.min(sy), px1.max(sx), py1.max(sy));
            }
        }
        println!("projected vertex box x {px0:.1}..{px1:.1} y {py0:.1}..{py1:.1}");
        for (got, want) in [(x0, px0), (x1 + 1, px1), (y0, py0), (y1 + 1, py1)] {
            assert!(
                (got as f32 - want).abs() < 1.5,
                "pixel box edge {got}, vertices {want}"
            );
        }
        // The robot's pixels have colours of their own: none of them is a sky colour, and
        // most differ from every ground pixel's colour.
        let mut ground_colors = std::collections::HashSet::new();
        let mut sky_colors = std::collections::HashSet::new();
        for (i, &l) in r.labels.iter().enumerate() {
            let c = [r.rgb[3 * i], r.rgb[3 * i + 1], r.rgb[3 * i + 2]];
            match l {
                LABEL_GROUND => ground_colors.insert(c),
                LABEL_SKY => sky_colors.insert(c),
                _ => false,
            };
        }
        let (mut own, mut robot_px) = (0usize, 0usize);
        for (i, &l) in r.labels.iter().enumerate() {
            if l == LABEL_ROBOT {
                let c = [r.rgb[3 * i], r.rgb[3 * i + 1], r.rgb[3 * i + 2]];
                robot_px += 1;
                own += (!ground_colors.contains(&c) && !sky_colors.contains(&c)) as usize;
            }
        }
        let own_frac = own as f64 / robot_px as f64;
        println!(
            "robot pixels with colours seen on neither ground nor sky: {:.1}%",
            100.0 * own_frac
        );
        assert!(own_frac > 0.8, "{own_frac}");

        // Lying on its side, the same camera rule: its box is flatter than standing.
        let mut lying = robot.standing_qpos();
        set_free_pose(
            &mut lying,
            DVec3::new(0.0, 0.0, 0.12),
            glam::DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2),
        );
        let stand_h = (y1 - y0) as f64;
        render_at(&mut r, &robot, &world, &lying);
        let (_, ly0, _, ly1, _) = bbox(&r, LABEL_ROBOT);
        let lying_h = (ly1 - ly0) as f64;
        println!("box height: standing {stand_h} px, lying on its side {lying_h} px");
        assert!(
            stand_h > 1.2 * lying_h,
            "standing {stand_h}, lying {lying_h}"
        );
    }

    #[test]
    fn frame_time_640x480() {
        let robot = go2w();
        let mut r = Renderer::for_robot(&robot, 640, 480);
        let flat = World::Flat(Plane::flat());
        let stairs = World::Terrain(Terrain::generate(
            &[TerrainKind::Stairs],
            0.5,
            1,
            1,
            0,
            &TerrainConfig::default(),
        ));
        let q = robot.standing_qpos();
        for (name, world) in [("flat", &flat), ("stairs", &stairs)] {
            render_at(&mut r, &robot, world, &q);
            let n = 20;
            let t = Instant::now();
            for _ in 0..n {
                render_at(&mut r, &robot, world, &q);
            }
            let ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;
            println!("render 640x480 on {name}: {ms:.1} ms per frame (one core)");
            // The frame shows ground and robot on terrain too.
            assert!(bbox(&r, LABEL_ROBOT).4 > 1000 && bbox(&r, LABEL_GROUND).4 > 50_000);
        }
    }

    #[test]
    fn clipping_keeps_the_visible_part() {
        let v = |z: f32| ClipVert {
            c: Vec3::new(0.0, 0.0, z),
            a: Vec3::splat(z),
        };
        let mut out = [ClipVert::default(); 4];
        assert_eq!(clip_near(&[v(1.0), v(2.0), v(3.0)], &mut out), 3);
        assert_eq!(clip_near(&[v(-1.0), v(2.0), v(3.0)], &mut out), 4);
        assert!(out[..4].iter().all(|c| c.c.z >= NEAR - 1e-6));
        assert_eq!(clip_near(&[v(-1.0), v(-2.0), v(3.0)], &mut out), 3);
        assert_eq!(clip_near(&[v(-1.0), v(-2.0), v(-3.0)], &mut out), 0);
    }

    #[test]
    fn raster_covers_a_triangle_once() {
        // Vertices off the pixel grid, so that no pixel centre lies on an edge.
        let mut hits = [0u8; 100];
        raster(
            10,
            10,
            [
                Vec3::new(0.25, 0.25, 1.0),
                Vec3::new(10.25, 0.25, 1.0),
                Vec3::new(0.25, 10.25, 1.0),
            ],
            |i, b0, b1, b2| {
                assert!((b0 + b1 + b2 - 1.0).abs() < 1e-5);
                hits[i] += 1;
            },
        );
        // Centres (x + .5, y + .5) with x + y <= 9: 55 of them.
        assert_eq!(hits.iter().map(|&h| h as usize).sum::<usize>(), 55);
        assert!(hits.iter().all(|&h| h <= 1));
    }

    #[test]
    fn font_draws_every_caption_character() {
        let question = glyph('?');
        for c in "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ .,-+:=/%()_".chars() {
            if c != '?' {
                assert_ne!(glyph(c), question, "{c} has no glyph");
            }
        }
        let (w, h) = (40, 10);
        let mut rgb = vec![0u8; w * h * 3];
        draw_text(&mut rgb, w, h, 0, 0, "1", 1, [255, 255, 255]);
        let lit = rgb.chunks(3).filter(|p| p[0] == 255).count();
        // The glyph '1' has 10 set pixels.
        assert_eq!(lit, 10);
        assert_eq!(text_width("T=1.00 S", 2), (6 * 8 - 1) * 2);
    }
}
