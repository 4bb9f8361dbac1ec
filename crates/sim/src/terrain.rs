//! Heightfield terrains and the generators of the paper's five evaluation terrains.
//!
//! A [`Heightfield`] is a grid of heights (Isaac Lab's resolution: 0.1 m horizontal, 5 mm
//! vertical), each cell split into two triangles along its diagonal, so heights interpolate
//! linearly and every point has the normal of a real surface (a stair edge is a steep
//! triangle, not an averaged bump). Outside the grid the border height continues.
//!
//! [`Terrain::generate`] lays out tiles of 8 m x 8 m, one per environment slot, each made by a
//! generator with a difficulty `d` in [0, 1] and a seed, following Isaac Lab's generators.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::collision::Ground;

/// How far (m) the faces beside an edge must fold down for it to be a ridge.
const RIDGE: f64 = 0.002;

/// A regular grid of heights; cell `(i, j)` spans `[x0 + i h, x0 + (i + 1) h]` in x.
#[derive(Clone, Debug, PartialEq)]
pub struct Heightfield {
    /// World x of sample column 0 (m).
    pub x0: f64,
    /// World y of sample row 0 (m).
    pub y0: f64,
    /// Horizontal spacing (m).
    pub spacing: f64,
    /// Samples along x.
    pub nx: usize,
    /// Samples along y.
    pub ny: usize,
    /// Heights, row-major `[j * nx + i]` (m); see [`Heightfield::heights`].
    heights: Vec<f64>,
    /// Per sample `(i, j)`: bits 0, 1, 2 mark its x edge, y edge and cell diagonal as
    /// ridges, bit 3 a feature vertex, convex or a ridge's end (see
    /// [`Ground::for_each_edge_near`] and [`Ground::for_each_vertex_near`]). Found once from
    /// the heights, so that the queries visit those few instead of testing every edge near a
    /// shape at every step.
    features: Vec<u8>,
}

const X_EDGE: u8 = 1;
const Y_EDGE: u8 = 2;
const DIAGONAL: u8 = 4;
const VERTEX: u8 = 8;

impl Heightfield {
    /// A field of `nx * ny` samples (`nx, ny >= 2`), row-major `[j * nx + i]`.
    pub fn from_heights(
        x0: f64,
        y0: f64,
        spacing: f64,
        nx: usize,
        ny: usize,
        heights: Vec<f64>,
    ) -> Heightfield {
        assert!(
            nx >= 2 && ny >= 2,
            "a heightfield needs 2 x 2 samples, got {nx} x {ny}"
        );
        assert_eq!(heights.len(), nx * ny, "{nx} x {ny} samples");
        let mut field = Heightfield {
            x0,
            y0,
            spacing,
            nx,
            ny,
            heights,
            features: Vec::new(),
        };
        field.features = field.find_features();
        field
    }

    /// A flat field of `nx * ny` samples at height 0.
    pub fn flat(x0: f64, y0: f64, spacing: f64, nx: usize, ny: usize) -> Heightfield {
        Heightfield::from_heights(x0, y0, spacing, nx, ny, vec![0.0; nx * ny])
    }

    /// Heights, row-major `[j * nx + i]` (m).
    pub fn heights(&self) -> &[f64] {
        &self.heights
    }

    /// World position of sample `(i, j)`.
    #[inline]
    fn point(&self, i: usize, j: usize) -> DVec3 {
        DVec3::new(
            self.x0 + i as f64 * self.spacing,
            self.y0 + j as f64 * self.spacing,
            self.at(i, j),
        )
    }

    /// The ridge and convex-vertex bits of every sample.
    fn find_features(&self) -> Vec<u8> {
        let (nx, ny) = (self.nx, self.ny);
        let mut features = vec![0u8; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let a = self.point(i, j);
                let mut bits = 0;
                if i + 1 < nx
                    && j >= 1
                    && j + 1 < ny
                    && is_ridge(
                        a,
                        self.point(i + 1, j),
                        self.point(i + 1, j + 1),
                        self.point(i, j - 1),
                    )
                {
                    bits |= X_EDGE;
                }
                if j + 1 < ny
                    && i >= 1
                    && i + 1 < nx
                    && is_ridge(
                        a,
                        self.point(i, j + 1),
                        self.point(i + 1, j + 1),
                        self.point(i - 1, j),
                    )
                {
                    bits |= Y_EDGE;
                }
                if i + 1 < nx
                    && j + 1 < ny
                    && is_ridge(
                        a,
                        self.point(i + 1, j + 1),
                        self.point(i + 1, j),
                        self.point(i, j + 1),
                    )
                {
                    bits |= DIAGONAL;
                }
                // Only convex vertices (above the mean of their four neighbours: the top of an
                // edge, a peak) and ridges' ends (below) can reach into a shape between its
                // candidate points; flat and planar regions are covered by the shapes' own
                // points.
                let (ii, jj) = (i as isize, j as isize);
                let mean = 0.25
                    * (self.sample(ii - 1, jj)
                        + self.sample(ii + 1, jj)
                        + self.sample(ii, jj - 1)
                        + self.sample(ii, jj + 1));
                if a.z - mean > 0.002 {
                    bits |= VERTEX;
                }
                features[j * nx + i] = bits;
            }
        }
        // A ridge's ends are vertices too. Where two ridges meet at a pit's corner (the rim
        // of an inverted stair), all four neighbours lie on the rim, so the test above
        // misses the corner; yet a box pressed onto it has the corner for its deepest ground
        // point, which neither ridge's search reports (its ends are left to the vertices).
        // A Go2-W base sank 13.4 mm onto one so.
        for j in 0..ny {
            for i in 0..nx {
                let bits = features[j * nx + i];
                let mut mark = |i: usize, j: usize| features[j * nx + i] |= VERTEX;
                if bits & X_EDGE != 0 {
                    mark(i, j);
                    mark(i + 1, j);
                }
                if bits & Y_EDGE != 0 {
                    mark(i, j);
                    mark(i, j + 1);
                }
                if bits & DIAGONAL != 0 {
                    mark(i, j);
                    mark(i + 1, j + 1);
                }
            }
        }
        features
    }

    #[inline]
    fn at(&self, i: usize, j: usize) -> f64 {
        self.heights[j * self.nx + i]
    }

    /// Sample height with indices clamped into the grid.
    #[inline]
    pub fn sample(&self, i: isize, j: isize) -> f64 {
        let i = i.clamp(0, self.nx as isize - 1) as usize;
        let j = j.clamp(0, self.ny as isize - 1) as usize;
        self.at(i, j)
    }

    /// Grid indices `(i0, i1, j0, j1)` whose spacing-wide intervals hold the corners of the
    /// square of half-side `half` around `(x, y)`, clamped to `0..=last_i` and `0..=last_j`
    /// (the last cell is `n - 2`, the last sample `n - 1`).
    fn span(
        &self,
        x: f64,
        y: f64,
        half: f64,
        last_i: usize,
        last_j: usize,
    ) -> (usize, usize, usize, usize) {
        let index =
            |v: f64, last: usize| ((v / self.spacing).floor().clamp(0.0, last as f64)) as usize;
        (
            index(x - half - self.x0, last_i),
            index(x + half - self.x0, last_i),
            index(y - half - self.y0, last_j),
            index(y + half - self.y0, last_j),
        )
    }

    /// Lowest and highest sample.
    pub fn range(&self) -> (f64, f64) {
        self.heights
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &h| {
                (lo.min(h), hi.max(h))
            })
    }
}

impl Ground for Heightfield {
    /// Height and normal of the triangle under `(x, y)`; cells split along the diagonal from
    /// `(i, j)` to `(i + 1, j + 1)`.
    fn height_normal(&self, x: f64, y: f64) -> (f64, DVec3) {
        let h = self.spacing;
        // Clamp into the grid: outside, the border cells extend flat.
        let max_x = (self.nx - 1) as f64 * h;
        let max_y = (self.ny - 1) as f64 * h;
        let u = (x - self.x0).clamp(0.0, max_x);
        let v = (y - self.y0).clamp(0.0, max_y);
        let inv = 1.0 / h;
        let (su, sv) = (u * inv, v * inv);
        let i = (su as usize).min(self.nx - 2);
        let j = (sv as usize).min(self.ny - 2);
        let fx = su - i as f64;
        let fy = sv - j as f64;
        let z00 = self.at(i, j);
        let z10 = self.at(i + 1, j);
        let z01 = self.at(i, j + 1);
        let z11 = self.at(i + 1, j + 1);
        // Plane z = z0 + a fx + b fy over the triangle; slopes per metre are a/h, b/h.
        let (z, a, b) = if fx >= fy {
            // Lower triangle (00, 10, 11).
            (
                z00 + (z10 - z00) * fx + (z11 - z10) * fy,
                z10 - z00,
                z11 - z10,
            )
        } else {
            // Upper triangle (00, 01, 11).
            (
                z00 + (z11 - z01) * fx + (z01 - z00) * fy,
                z11 - z01,
                z01 - z00,
            )
        };
        let n = face_normal(a, b, h);
        // Beyond the border the surface is flat at the border height.
        let outside =
            x - self.x0 < 0.0 || x - self.x0 > max_x || y - self.y0 < 0.0 || y - self.y0 > max_y;
        if outside {
            (z, DVec3::Z)
        } else {
            (z, n)
        }
    }

    fn depth(&self, p: DVec3) -> Option<(f64, DVec3)> {
        let (z, _) = self.height_normal(p.x, p.y);
        // Straight up is one way out, so the nearest surface point is within this radius.
        let r = z - p.z;
        if r <= 0.0 {
            return None;
        }
        let h = self.spacing;
        let (i0, i1, j0, j1) = self.span(p.x, p.y, r, self.nx - 2, self.ny - 2);
        let mut best = (r * r, DVec3::new(p.x, p.y, z));
        for j in j0..=j1 {
            for i in i0..=i1 {
                let corner = |di: usize, dj: usize| {
                    DVec3::new(
                        self.x0 + (i + di) as f64 * h,
                        self.y0 + (j + dj) as f64 * h,
                        self.at(i + di, j + dj),
                    )
                };
                let (a, c) = (corner(0, 0), corner(1, 1));
                for b in [corner(1, 0), corner(0, 1)] {
                    let q = closest_on_triangle(p, a, b, c);
                    let d2 = (q - p).length_squared();
                    if d2 < best.0 {
                        best = (d2, q);
                    }
                }
            }
        }
        let (d2, q) = best;
        let d = d2.sqrt();
        if d < 1e-9 {
            return None;
        }
        Some((-d, (q - p) / d))
    }

    /// The triangle under `(x, y)` first, then every triangle of the cells the square of
    /// half-side `radius` touches, row by row (repeats included: the caller keeps distinct
    /// ones); beyond the border, the flat border's normal.
    fn for_each_normal_near(&self, x: f64, y: f64, radius: f64, f: &mut dyn FnMut(DVec3)) {
        f(self.height_normal(x, y).1);
        let h = self.spacing;
        let (u0, u1) = (x - radius - self.x0, x + radius - self.x0);
        let (v0, v1) = (y - radius - self.y0, y + radius - self.y0);
        let (max_x, max_y) = ((self.nx - 1) as f64 * h, (self.ny - 1) as f64 * h);
        if u0 < 0.0 || v0 < 0.0 || u1 > max_x || v1 > max_y {
            f(DVec3::Z);
        }
        let (i0, i1, j0, j1) = self.span(x, y, radius, self.nx - 2, self.ny - 2);
        for j in j0..=j1 {
            for i in i0..=i1 {
                let z00 = self.at(i, j);
                let z10 = self.at(i + 1, j);
                let z01 = self.at(i, j + 1);
                let z11 = self.at(i + 1, j + 1);
                if z00 == z10 && z00 == z01 && z00 == z11 {
                    f(DVec3::Z);
                    continue;
                }
                // The two triangles' slopes, as in `height_normal`.
                for (a, b) in [(z10 - z00, z11 - z10), (z11 - z01, z01 - z00)] {
                    f(face_normal(a, b, h));
                }
            }
        }
    }

    /// The highest sample of the cells the square touches (the triangles interpolate
    /// between samples, so none rises above them).
    fn max_height_near(&self, x: f64, y: f64, half_side: f64) -> f64 {
        let (i0, i1, j0, j1) = self.span(x, y, half_side, self.nx - 1, self.ny - 1);
        let (i1, j1) = ((i1 + 1).min(self.nx - 1), (j1 + 1).min(self.ny - 1));
        let mut top = f64::NEG_INFINITY;
        for j in j0..=j1 {
            for i in i0..=i1 {
                top = top.max(self.at(i, j));
            }
        }
        top
    }

    /// The grid's x edges `(i, j)-(i+1, j)`, y edges `(i, j)-(i, j+1)` and cell diagonals
    /// `(i, j)-(i+1, j+1)` (ids `3 (j nx + i) + 0, 1, 2`) that are ridges: the triangles on
    /// their two sides fold down by more than 2 mm, as at a stair's or box's top edge.
    fn for_each_edge_near(
        &self,
        x: f64,
        y: f64,
        half_side: f64,
        f: &mut dyn FnMut(usize, DVec3, DVec3),
    ) {
        let (i0, i1, j0, j1) = self.span(x, y, half_side, self.nx - 1, self.ny - 1);
        for j in j0..=j1 {
            for i in i0..=i1 {
                let bits = self.features[j * self.nx + i];
                if bits & (X_EDGE | Y_EDGE | DIAGONAL) == 0 {
                    continue;
                }
                let id = 3 * (j * self.nx + i);
                let a = self.point(i, j);
                if bits & X_EDGE != 0 {
                    f(id, a, self.point(i + 1, j));
                }
                if bits & Y_EDGE != 0 {
                    f(id + 1, a, self.point(i, j + 1));
                }
                if bits & DIAGONAL != 0 {
                    f(id + 2, a, self.point(i + 1, j + 1));
                }
            }
        }
    }

    fn for_each_vertex_near(&self, x: f64, y: f64, radius: f64, f: &mut dyn FnMut(usize, DVec3)) {
        let h = self.spacing;
        let i0 = (((x - radius - self.x0) / h).ceil().max(0.0)) as usize;
        let j0 = (((y - radius - self.y0) / h).ceil().max(0.0)) as usize;
        let i1 = (((x + radius - self.x0) / h).floor() as isize).min(self.nx as isize - 1);
        let j1 = (((y + radius - self.y0) / h).floor() as isize).min(self.ny as isize - 1);
        if i1 < 0 || j1 < 0 {
            return;
        }
        for j in j0..=j1 as usize {
            for i in i0..=i1 as usize {
                if self.features[j * self.nx + i] & VERTEX == 0 {
                    continue;
                }
                let p = self.point(i, j);
                if (p.x - x).powi(2) + (p.y - y).powi(2) > radius * radius {
                    continue;
                }
                f(j * self.nx + i, p);
            }
        }
    }
}

/// Edge a-b with the triangles (a, b, c) and (a, b, d) on its sides: a ridge when d is
/// below the plane of (a, b, c) by more than [`RIDGE`].
fn is_ridge(a: DVec3, b: DVec3, c: DVec3, d: DVec3) -> bool {
    // Most edges lie in flat ground.
    if a.z == b.z && a.z == c.z && a.z == d.z {
        return false;
    }
    let n = (b - a).cross(c - a);
    let n = if n.z < 0.0 { -n } else { n };
    n.dot(d - a) < -RIDGE * n.length()
}

/// Unit normal of a face rising by `a` along x and `b` along y over one cell of side `h`.
#[inline]
fn face_normal(a: f64, b: f64, h: f64) -> DVec3 {
    if a == 0.0 && b == 0.0 {
        return DVec3::Z;
    }
    DVec3::new(-a, -b, h) * (1.0 / (a * a + b * b + h * h).sqrt())
}

/// The point of triangle `(a, b, c)` nearest to `p` (Ericson, Real-Time Collision
/// Detection, 5.1.5).
fn closest_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// The terrains of the paper's evaluation (Sec. IV-E), plus flat.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TerrainKind {
    /// Flat ground.
    Flat,
    /// Random boxes: a 0.45 m grid of platforms 0.05 .. 0.2 m high.
    Boxes,
    /// Random rough ground: uniform noise of amplitude 0.02 .. 0.10 m.
    Rough,
    /// Pyramid of slopes, 20% .. 60% gradient, 3 m platform on top.
    Slopes,
    /// Pyramid stairs, steps 0.05 .. 0.23 m high and 0.3 m wide, 3 m platform on top.
    Stairs,
    /// Inverted pyramid stairs (descending into a 3 m pit).
    StairsInv,
}

impl TerrainKind {
    /// All kinds, flat first.
    pub const ALL: [TerrainKind; 6] = [
        TerrainKind::Flat,
        TerrainKind::Boxes,
        TerrainKind::Rough,
        TerrainKind::Slopes,
        TerrainKind::Stairs,
        TerrainKind::StairsInv,
    ];

    /// The command-line name.
    pub fn name(&self) -> &'static str {
        match self {
            TerrainKind::Flat => "flat",
            TerrainKind::Boxes => "boxes",
            TerrainKind::Rough => "rough",
            TerrainKind::Slopes => "slopes",
            TerrainKind::Stairs => "stairs",
            TerrainKind::StairsInv => "stairs-inv",
        }
    }

    /// Parses a command-line name.
    pub fn parse(s: &str) -> Option<TerrainKind> {
        TerrainKind::ALL.into_iter().find(|k| k.name() == s)
    }
}

/// Generator settings: Isaac Lab's resolutions and the paper's ranges.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainConfig {
    /// Tile side (m).
    pub tile_size: f64,
    /// Horizontal resolution (m).
    pub horizontal_resolution: f64,
    /// Vertical resolution: heights are multiples of this (m).
    pub vertical_resolution: f64,
    /// Flat platform side at the centre of pyramid tiles (m).
    pub platform: f64,
    /// Random boxes: grid cell (m).
    pub box_grid: f64,
    /// Random boxes: height range at difficulty 0 and 1 (m).
    pub box_height: [f64; 2],
    /// Rough: noise amplitude at difficulty 0 and 1 (m).
    pub rough_noise: [f64; 2],
    /// Slopes: gradient at difficulty 0 and 1.
    pub slope: [f64; 2],
    /// Stairs: step height at difficulty 0 and 1 (m).
    pub step_height: [f64; 2],
    /// Stairs: step width (m).
    pub step_width: f64,
}

impl Default for TerrainConfig {
    fn default() -> Self {
        TerrainConfig {
            tile_size: 8.0,
            horizontal_resolution: 0.1,
            vertical_resolution: 0.005,
            platform: 3.0,
            box_grid: 0.45,
            box_height: [0.05, 0.2],
            rough_noise: [0.02, 0.10],
            slope: [0.2, 0.6],
            step_height: [0.05, 0.23],
            step_width: 0.3,
        }
    }
}

fn lerp(r: [f64; 2], d: f64) -> f64 {
    r[0] + (r[1] - r[0]) * d
}

/// SplitMix64: a tiny, well-known generator, so terrains depend on nothing but the seed.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Height at `(u, v)` (metres from the tile corner) of a tile of `kind`.
fn tile_height(
    kind: TerrainKind,
    cfg: &TerrainConfig,
    d: f64,
    u: f64,
    v: f64,
    rng: &mut SplitMix,
    cells: &[f64],
) -> f64 {
    let s = cfg.tile_size;
    // Distance to the nearest tile edge, and how far that is from the platform's edge.
    let edge = u.min(v).min(s - u).min(s - v);
    let to_platform = ((s - cfg.platform) * 0.5).max(0.0);
    match kind {
        TerrainKind::Flat => 0.0,
        TerrainKind::Boxes => {
            let n = (s / cfg.box_grid).ceil() as usize;
            let (ci, cj) = ((u / cfg.box_grid) as usize, (v / cfg.box_grid) as usize);
            cells[cj.min(n - 1) * n + ci.min(n - 1)]
        }
        TerrainKind::Rough => {
            let a = lerp(cfg.rough_noise, d);
            (rng.uniform() * 2.0 - 1.0) * a * 0.5
        }
        TerrainKind::Slopes => lerp(cfg.slope, d) * edge.min(to_platform),
        TerrainKind::Stairs | TerrainKind::StairsInv => {
            let step = (edge.min(to_platform) / cfg.step_width).floor();
            let h = step * lerp(cfg.step_height, d);
            if kind == TerrainKind::Stairs {
                h
            } else {
                -h
            }
        }
    }
}

/// A grid of tiles with the robot of environment `k` starting on tile `k % tiles`.
#[derive(Clone, Debug)]
pub struct Terrain {
    /// The heights of all tiles.
    pub field: Heightfield,
    /// Tiles along x.
    pub cols: usize,
    /// Tiles along y.
    pub rows: usize,
    /// Tile side (m).
    pub tile_size: f64,
    /// Kind of every tile.
    pub kinds: Vec<TerrainKind>,
}

impl Terrain {
    /// `rows x cols` tiles; tile `t` gets `kinds[t % kinds.len()]` at `difficulty`, drawn from
    /// `seed`. Tile `(0, 0)` is centred on the origin.
    pub fn generate(
        kinds: &[TerrainKind],
        difficulty: f64,
        rows: usize,
        cols: usize,
        seed: u64,
        cfg: &TerrainConfig,
    ) -> Terrain {
        let d = difficulty.clamp(0.0, 1.0);
        let h = cfg.horizontal_resolution;
        let per_tile = (cfg.tile_size / h).round() as usize;
        let nx = cols * per_tile + 1;
        let ny = rows * per_tile + 1;
        let x0 = -0.5 * cfg.tile_size;
        let mut heights = vec![0.0; nx * ny];
        let mut tile_kinds = Vec::with_capacity(rows * cols);
        for tr in 0..rows {
            for tc in 0..cols {
                let t = tr * cols + tc;
                let kind = kinds[t % kinds.len()];
                tile_kinds.push(kind);
                let mut rng = SplitMix(seed ^ (t as u64).wrapping_mul(0xA24B_AED4_963E_E407));
                // Random boxes: one height per grid cell.
                let n = (cfg.tile_size / cfg.box_grid).ceil() as usize;
                let hb = lerp(cfg.box_height, d);
                let cells: Vec<f64> = (0..n * n).map(|_| rng.uniform() * hb).collect();
                for j in 0..=per_tile {
                    for i in 0..=per_tile {
                        let (u, v) = (i as f64 * h, j as f64 * h);
                        let z = tile_height(kind, cfg, d, u, v, &mut rng, &cells);
                        let z = (z / cfg.vertical_resolution).round() * cfg.vertical_resolution;
                        let (gi, gj) = (tc * per_tile + i, tr * per_tile + j);
                        // Shared borders: the later tile wins, deterministically.
                        heights[gj * nx + gi] = z;
                    }
                }
            }
        }
        Terrain {
            field: Heightfield::from_heights(x0, x0, h, nx, ny, heights),
            cols,
            rows,
            tile_size: cfg.tile_size,
            kinds: tile_kinds,
        }
    }

    /// Number of tiles.
    pub fn tiles(&self) -> usize {
        self.rows * self.cols
    }

    /// Centre (x, y) of the tile for environment `env`.
    pub fn tile_center(&self, env: usize) -> (f64, f64) {
        let t = env % self.tiles();
        (
            (t % self.cols) as f64 * self.tile_size,
            (t / self.cols) as f64 * self.tile_size,
        )
    }
}

impl Ground for Terrain {
    #[inline]
    fn height_normal(&self, x: f64, y: f64) -> (f64, DVec3) {
        self.field.height_normal(x, y)
    }

    fn for_each_vertex_near(&self, x: f64, y: f64, radius: f64, f: &mut dyn FnMut(usize, DVec3)) {
        self.field.for_each_vertex_near(x, y, radius, f)
    }

    fn for_each_normal_near(&self, x: f64, y: f64, radius: f64, f: &mut dyn FnMut(DVec3)) {
        self.field.for_each_normal_near(x, y, radius, f)
    }

    fn max_height_near(&self, x: f64, y: f64, half_side: f64) -> f64 {
        self.field.max_height_near(x, y, half_side)
    }

    fn for_each_edge_near(
        &self,
        x: f64,
        y: f64,
        half_side: f64,
        f: &mut dyn FnMut(usize, DVec3, DVec3),
    ) {
        self.field.for_each_edge_near(x, y, half_side, f)
    }

    fn depth(&self, p: DVec3) -> Option<(f64, DVec3)> {
        self.field.depth(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heightfield_interpolates_planes_exactly_with_their_normal() {
        // z = 0.3 x - 0.1 y sampled on the grid is reproduced everywhere inside.
        let mut heights = vec![0.0; 21 * 21];
        for j in 0..21 {
            for i in 0..21 {
                let (x, y) = (-1.0 + 0.1 * i as f64, -1.0 + 0.1 * j as f64);
                heights[j * 21 + i] = 0.3 * x - 0.1 * y;
            }
        }
        let f = Heightfield::from_heights(-1.0, -1.0, 0.1, 21, 21, heights);
        let want_n = DVec3::new(-0.3, 0.1, 1.0).normalize();
        for (x, y) in [(0.0, 0.0), (0.123, -0.456), (0.77, 0.31), (-0.95, 0.99)] {
            let (z, n) = f.height_normal(x, y);
            assert!((z - (0.3 * x - 0.1 * y)).abs() < 1e-12);
            assert!((n - want_n).length() < 1e-12);
        }
    }

    #[test]
    fn generators_respect_their_ranges() {
        let cfg = TerrainConfig::default();
        for kind in TerrainKind::ALL {
            for d in [0.0, 0.5, 1.0] {
                let t = Terrain::generate(&[kind], d, 1, 1, 3, &cfg);
                let (lo, hi) = t.field.range();
                let steps = (0.05 + 0.18 * d) * ((8.0 - 3.0) / 2.0 / 0.3f64).floor();
                let (want_lo, want_hi) = match kind {
                    TerrainKind::Flat => (0.0, 0.0),
                    TerrainKind::Boxes => (0.0, 0.05 + 0.15 * d),
                    TerrainKind::Rough => (-(0.02 + 0.08 * d) / 2.0, (0.02 + 0.08 * d) / 2.0),
                    TerrainKind::Slopes => (0.0, (0.2 + 0.4 * d) * 2.5),
                    TerrainKind::Stairs => (0.0, steps),
                    TerrainKind::StairsInv => (-steps, 0.0),
                };
                let tol = 0.0026;
                assert!(
                    lo >= want_lo - tol && hi <= want_hi + tol,
                    "{kind:?} d {d}: range {lo}..{hi} vs {want_lo}..{want_hi}"
                );
                if kind != TerrainKind::Flat {
                    assert!(
                        hi - lo > 0.5 * (want_hi - want_lo),
                        "{kind:?} d {d}: too flat ({lo}..{hi})"
                    );
                }
                // Heights sit on the 5 mm grid.
                assert!(t
                    .field
                    .heights()
                    .iter()
                    .all(|h| ((h / 0.005) - (h / 0.005).round()).abs() < 1e-9));
            }
        }
        // Same seed, same field; another seed, another field.
        let a = Terrain::generate(&[TerrainKind::Rough], 0.5, 1, 1, 1, &cfg);
        let b = Terrain::generate(&[TerrainKind::Rough], 0.5, 1, 1, 1, &cfg);
        let c = Terrain::generate(&[TerrainKind::Rough], 0.5, 1, 1, 2, &cfg);
        assert_eq!(a.field, b.field);
        assert_ne!(a.field, c.field);
    }

    #[test]
    fn stairs_have_the_configured_step_height() {
        let cfg = TerrainConfig::default();
        let t = Terrain::generate(&[TerrainKind::Stairs], 1.0, 1, 1, 0, &cfg);
        // Walking in from the tile edge along y = 0, heights rise in steps of 0.23 m.
        let (z_outer, n_outer) = t.height_normal(-3.95, 0.0);
        let (z_next, _) = t.height_normal(-3.65, 0.0);
        assert!(z_outer.abs() < 1e-9 && n_outer.z > 0.999);
        assert!((z_next - 0.23).abs() < 0.003, "second step at {z_next}");
    }

    /// The feature bits found once give the queries exactly what testing every edge and
    /// vertex in reach gives, on every generator.
    #[test]
    fn cached_ridges_and_vertices_match_a_scan_of_every_edge() {
        let cfg = TerrainConfig::default();
        for kind in TerrainKind::ALL {
            let t = Terrain::generate(&[kind], 0.7, 1, 1, 3, &cfg);
            let f = &t.field;
            let mut rng = SplitMix(11);
            for _ in 0..200 {
                let (x, y) = (8.4 * rng.uniform() - 4.2, 8.4 * rng.uniform() - 4.2);
                let r = 0.05 + 0.3 * rng.uniform();
                let p = |i: usize, j: usize| f.point(i, j);
                // Ridges by kind (x, y, diagonal) from sample (i, j), tested afresh.
                let (n, m) = (f.nx as isize, f.ny as isize);
                let ridge = |i: isize, j: isize, kind: usize| {
                    let q = |di: isize, dj: isize| p((i + di) as usize, (j + dj) as usize);
                    let inside = |i0: isize, i1: isize, j0: isize, j1: isize| {
                        i + i0 >= 0 && i + i1 < n && j + j0 >= 0 && j + j1 < m
                    };
                    match kind {
                        0 => inside(0, 1, -1, 1) && is_ridge(q(0, 0), q(1, 0), q(1, 1), q(0, -1)),
                        1 => inside(-1, 1, 0, 1) && is_ridge(q(0, 0), q(0, 1), q(1, 1), q(-1, 0)),
                        _ => inside(0, 1, 0, 1) && is_ridge(q(0, 0), q(1, 1), q(1, 0), q(0, 1)),
                    }
                };
                let mut got = Vec::new();
                f.for_each_edge_near(x, y, r, &mut |id, a, b| got.push((id, a, b)));
                let mut want = Vec::new();
                let (i0, i1, j0, j1) = f.span(x, y, r, f.nx - 1, f.ny - 1);
                for j in j0..=j1 {
                    for i in i0..=i1 {
                        let id = 3 * (j * f.nx + i);
                        let ends = [(i + 1, j), (i, j + 1), (i + 1, j + 1)];
                        for (k, &(ei, ej)) in ends.iter().enumerate() {
                            if ridge(i as isize, j as isize, k) {
                                want.push((id + k, p(i, j), p(ei, ej)));
                            }
                        }
                    }
                }
                assert_eq!(got, want, "{kind:?} edges near ({x}, {y}), {r}");
                let mut got = Vec::new();
                f.for_each_vertex_near(x, y, r, &mut |id, q| got.push((id, q)));
                let mut want = Vec::new();
                for j in 0..f.ny {
                    for i in 0..f.nx {
                        let q = p(i, j);
                        let (ii, jj) = (i as isize, j as isize);
                        let mean = 0.25
                            * (f.sample(ii - 1, jj)
                                + f.sample(ii + 1, jj)
                                + f.sample(ii, jj - 1)
                                + f.sample(ii, jj + 1));
                        let ridge_end = ridge(ii, jj, 0)
                            || ridge(ii - 1, jj, 0)
                            || ridge(ii, jj, 1)
                            || ridge(ii, jj - 1, 1)
                            || ridge(ii, jj, 2)
                            || ridge(ii - 1, jj - 1, 2);
                        if (q.x - x).powi(2) + (q.y - y).powi(2) <= r * r
                            && (q.z - mean > 0.002 || ridge_end)
                        {
                            want.push((j * f.nx + i, q));
                        }
                    }
                }
                assert_eq!(got, want, "{kind:?} vertices near ({x}, {y}), {r}");
            }
            if kind != TerrainKind::Flat {
                assert!(
                    f.features.iter().any(|&b| b != 0),
                    "{kind:?}: no features at all"
                );
            }
        }
    }

    /// A pit's corner: every neighbour of the corner sample lies on the rim, so it is no
    /// higher than their mean, but two ridges end there and it is the ground point a box
    /// pressed onto the corner meets first.
    #[test]
    fn a_pit_corner_where_two_ridges_meet_is_a_vertex() {
        // 0.1 m deep for x < 1 and y < 1; the rim's corner is the sample (10, 10).
        let mut heights = vec![0.0; 21 * 21];
        for j in 0..10 {
            for i in 0..10 {
                heights[j * 21 + i] = -0.1;
            }
        }
        let f = Heightfield::from_heights(0.0, 0.0, 0.1, 21, 21, heights);
        let mut ridges = Vec::new();
        f.for_each_edge_near(1.0, 1.0, 0.05, &mut |_, a, b| ridges.push((a, b)));
        assert!(
            ridges
                .iter()
                .any(|(a, b)| *b == DVec3::new(1.0, 1.0, 0.0) && a.x == 1.0)
                && ridges
                    .iter()
                    .any(|(a, b)| *b == DVec3::new(1.0, 1.0, 0.0) && a.y == 1.0),
            "the rim's two ridges end at the corner: {ridges:?}"
        );
        let mut vertices = Vec::new();
        f.for_each_vertex_near(1.0, 1.0, 0.05, &mut |id, v| vertices.push((id, v)));
        assert_eq!(vertices, vec![(10 * 21 + 10, DVec3::new(1.0, 1.0, 0.0))]);
        // Flat ground away from the pit has none.
        let mut none = 0;
        f.for_each_vertex_near(1.6, 1.6, 0.3, &mut |_, _| none += 1);
        assert_eq!(none, 0);
    }

    /// A step of 0.14 m whose riser spans the cell x in [1.0, 1.1].
    fn step_field() -> Heightfield {
        let mut heights = vec![0.0; 30 * 10];
        for j in 0..10 {
            for i in 11..30 {
                heights[j * 30 + i] = 0.14;
            }
        }
        Heightfield::from_heights(0.0, 0.0, 0.1, 30, 10, heights)
    }

    #[test]
    fn depth_below_a_step_edge_is_the_way_out_through_the_riser() {
        let f = step_field();
        // Just behind the edge, 40 mm below the tread: the plane under it says 40 mm, the
        // nearest surface is the riser, 5 mm horizontally and 40 mm down its slope.
        let p = DVec3::new(1.105, 0.45, 0.10);
        let (z, _) = f.height_normal(p.x, p.y);
        assert!((z - 0.14).abs() < 1e-12);
        let (d, n) = f.depth(p).unwrap();
        // Distance in the xz-plane to the line through (1.0, 0) and (1.1, 0.14).
        let (ux, uz) = (0.1 / 0.1f64.hypot(0.14), 0.14 / 0.1f64.hypot(0.14));
        let (rx, rz) = (p.x - 1.0, p.z);
        let expect = (rx * uz - rz * ux).abs();
        assert!((d + expect).abs() < 1e-9, "depth {d}, expected -{expect}");
        assert!(expect < 0.03, "the riser should be nearer than the tread");
        assert!(n.x < -0.5 && n.z > 0.5 && n.y.abs() < 1e-9, "normal {n}");
        // Above the surface there is no depth; on a flat part it is the vertical distance.
        assert!(f.depth(DVec3::new(0.5, 0.45, 0.01)).is_none());
        let (d, n) = f.depth(DVec3::new(0.5, 0.45, -0.01)).unwrap();
        assert!((d + 0.01).abs() < 1e-12 && (n.z - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_step_has_ridges_along_its_top_edge_only_and_two_faces_beside_it() {
        // Top edge at x = 1.1.
        let f = step_field();
        let mut edges = Vec::new();
        f.for_each_edge_near(1.05, 0.45, 0.5, &mut |id, a, b| edges.push((id, a, b)));
        // The y edges of the top row within the square, y from 0 to 0.9 in steps of 0.1.
        assert_eq!(edges.len(), 9, "{edges:?}");
        for (id, a, b) in &edges {
            assert_eq!(id % 3, 1, "not a y edge: {id}");
            for p in [a, b] {
                assert!(
                    (p.x - 1.1).abs() < 1e-12 && (p.z - 0.14).abs() < 1e-12,
                    "{p}"
                );
            }
        }
        // Flat ground has none.
        let mut none = 0;
        f.for_each_edge_near(2.0, 0.45, 0.3, &mut |_, _, _| none += 1);
        assert_eq!(none, 0);
        // Beside the riser: the tread's normal and the riser's.
        let mut normals: Vec<DVec3> = Vec::new();
        f.for_each_normal_near(0.95, 0.45, 0.1, &mut |n| {
            if !normals.iter().any(|o| o.dot(n) > 1.0 - 1e-9) {
                normals.push(n)
            }
        });
        let riser = DVec3::new(-0.14, 0.0, 0.1).normalize();
        assert_eq!(normals.len(), 2, "{normals:?}");
        assert!(normals[0] == DVec3::Z && (normals[1] - riser).length() < 1e-12);
        assert_eq!(f.max_height_near(0.95, 0.45, 0.1), 0.14);
        assert_eq!(f.max_height_near(0.85, 0.45, 0.04), 0.0);
    }

    #[test]
    fn closest_point_on_a_triangle_in_each_region() {
        let (a, b, c) = (DVec3::ZERO, DVec3::X, DVec3::Y);
        for (p, q) in [
            (DVec3::new(0.2, 0.2, 1.0), DVec3::new(0.2, 0.2, 0.0)), // face
            (DVec3::new(-1.0, -1.0, 0.5), a),                       // vertex a
            (DVec3::new(2.0, -0.5, 0.0), b),                        // vertex b
            (DVec3::new(-0.5, 2.0, 0.0), c),                        // vertex c
            (DVec3::new(0.5, -1.0, 0.0), DVec3::new(0.5, 0.0, 0.0)), // edge ab
            (DVec3::new(-1.0, 0.5, 0.0), DVec3::new(0.0, 0.5, 0.0)), // edge ac
            (DVec3::new(1.0, 1.0, 0.0), DVec3::new(0.5, 0.5, 0.0)), // edge bc
        ] {
            let got = closest_on_triangle(p, a, b, c);
            assert!((got - q).length() < 1e-12, "{p}: {got} instead of {q}");
        }
    }
}
