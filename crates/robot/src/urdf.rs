//! URDF to [`uprise_sim::Model`].
//!
//! Parsed with `roxmltree` (which keeps every element's position, so each error names the
//! file, line, and element). Fixed joints are merged into their parent link; joints listed in
//! [`LoadOptions::locked`] are treated as fixed too (the wheel-fixed variant of a robot).
//! Collision primitives: `<box>`, `<cylinder>`, `<sphere>`, and the common extension
//! `<capsule radius length>`; meshes are skipped (we only simulate primitives).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3};
use roxmltree::{Document, Node};
use uprise_sim::model::{BodySpec, DofProps, Geom, JointKind, Model, Options, Shape, WORLD};
use uprise_sim::spatial::RigidInertia;

/// A URDF that could not be turned into a model.
#[derive(Debug, thiserror::Error)]
#[error("{}:{line}: {element}: {message}", file.display())]
pub struct UrdfError {
    /// The file (or label) being read.
    pub file: PathBuf,
    /// 1-based line of the offending element (0 if unknown).
    pub line: u32,
    /// The element, e.g. `link 'FL_calf' <inertial>`.
    pub element: String,
    /// What is wrong.
    pub message: String,
}

/// How to build the model.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Give the root link a free joint (a floating base); otherwise it is welded to the world.
    pub floating: bool,
    /// Joints to treat as fixed (for example the wheels, for the wheel-fixed variant).
    pub locked: Vec<String>,
    /// Simulator settings for the model.
    pub opt: Options,
}

/// Reads and converts a URDF file.
pub fn load_urdf(path: &Path, opts: &LoadOptions) -> Result<Model, UrdfError> {
    let text = std::fs::read_to_string(path).map_err(|e| UrdfError {
        file: path.to_path_buf(),
        line: 0,
        element: "file".into(),
        message: e.to_string(),
    })?;
    parse_urdf(&text, path, opts)
}

struct Ctx<'a> {
    file: &'a Path,
    doc: &'a Document<'a>,
}

impl Ctx<'_> {
    fn err(&self, node: Node, element: impl Into<String>, message: impl Into<String>) -> UrdfError {
        UrdfError {
            file: self.file.to_path_buf(),
            line: self.doc.text_pos_at(node.range().start).row,
            element: element.into(),
            message: message.into(),
        }
    }

    fn float(&self, node: Node, what: &str, attr: &str) -> Result<f64, UrdfError> {
        let raw = node
            .attribute(attr)
            .ok_or_else(|| self.err(node, what, format!("missing attribute '{attr}'")))?;
        let v: f64 = raw.trim().parse().map_err(|_| {
            self.err(
                node,
                what,
                format!("attribute '{attr}' is not a number: '{raw}'"),
            )
        })?;
        if !v.is_finite() {
            return Err(self.err(node, what, format!("attribute '{attr}' is not finite")));
        }
        Ok(v)
    }

    fn float_or(&self, node: Node, what: &str, attr: &str, default: f64) -> Result<f64, UrdfError> {
        if node.attribute(attr).is_some() {
            self.float(node, what, attr)
        } else {
            Ok(default)
        }
    }

    fn vec3(&self, node: Node, what: &str, attr: &str, default: DVec3) -> Result<DVec3, UrdfError> {
        let Some(raw) = node.attribute(attr) else {
            return Ok(default);
        };
        let parts: Vec<f64> = raw
            .split_whitespace()
            .filter_map(|s| s.parse().ok())
            .collect();
        if parts.len() != 3
            || raw.split_whitespace().count() != 3
            || parts.iter().any(|x| !x.is_finite())
        {
            return Err(self.err(
                node,
                what,
                format!("attribute '{attr}' needs three numbers, got '{raw}'"),
            ));
        }
        Ok(DVec3::new(parts[0], parts[1], parts[2]))
    }

    /// `<origin xyz rpy>` child of `node` (identity when absent).
    fn origin(&self, node: Node, what: &str) -> Result<(DVec3, DMat3), UrdfError> {
        match child(node, "origin") {
            None => Ok((DVec3::ZERO, DMat3::IDENTITY)),
            Some(o) => {
                let what = format!("{what} <origin>");
                let xyz = self.vec3(o, &what, "xyz", DVec3::ZERO)?;
                let rpy = self.vec3(o, &what, "rpy", DVec3::ZERO)?;
                Ok((xyz, rpy_matrix(rpy)))
            }
        }
    }
}

fn child<'a, 'i>(node: Node<'a, 'i>, name: &str) -> Option<Node<'a, 'i>> {
    node.children()
        .find(|c| c.is_element() && c.tag_name().name() == name)
}

/// URDF roll-pitch-yaw (fixed axes X, then Y, then Z): `R = Rz(y) Ry(p) Rx(r)`.
pub fn rpy_matrix(rpy: DVec3) -> DMat3 {
    DMat3::from_rotation_z(rpy.z) * DMat3::from_rotation_y(rpy.y) * DMat3::from_rotation_x(rpy.x)
}

struct Link<'a, 'i> {
    node: Node<'a, 'i>,
    name: String,
}

struct Joint<'a, 'i> {
    node: Node<'a, 'i>,
    name: String,
    kind: String,
    parent: usize,
    child: usize,
}

/// Elements nested deeper than this are refused before parsing: the XML parser recurses
/// once per level (20,000 levels overflowed the stack); a URDF nests about four.
const MAX_XML_DEPTH: usize = 1000;

/// The deepest element nesting of `text` and the line where it is reached, by a scan of its
/// tags (comments, CDATA, processing instructions and declarations skipped, quoted attribute
/// values read through). Malformed text stops the scan; the parser then reports it.
fn xml_depth(text: &str) -> (usize, usize) {
    let b = text.as_bytes();
    let find = |from: usize, pat: &[u8]| {
        b[from..]
            .windows(pat.len())
            .position(|w| w == pat)
            .map(|p| from + p + pat.len())
    };
    let (mut i, mut depth, mut deepest, mut at) = (0, 0usize, 0, 0);
    while i < b.len() {
        if b[i] != b'<' {
            i += 1;
            continue;
        }
        let rest = &b[i..];
        let skip = if rest.starts_with(b"<!--") {
            find(i, b"-->")
        } else if rest.starts_with(b"<![CDATA[") {
            find(i, b"]]>")
        } else if rest.starts_with(b"<?") {
            find(i, b"?>")
        } else if rest.starts_with(b"<!") {
            // A declaration, with any internal subset in brackets.
            let mut j = i + 2;
            let mut bracket = 0i32;
            while j < b.len() && !(b[j] == b'>' && bracket <= 0) {
                bracket += (b[j] == b'[') as i32 - (b[j] == b']') as i32;
                j += 1;
            }
            (j < b.len()).then_some(j + 1)
        } else {
            // A start or end tag: to its '>', outside quoted values.
            let mut j = i + 1;
            let mut quote = None;
            while j < b.len() {
                match (quote, b[j]) {
                    (None, b'"' | b'\'') => quote = Some(b[j]),
                    (Some(q), c) if c == q => quote = None,
                    (None, b'>') => break,
                    _ => {}
                }
                j += 1;
            }
            if j == b.len() {
                None
            } else {
                if rest.starts_with(b"</") {
                    depth = depth.saturating_sub(1);
                } else if b[j - 1] != b'/' {
                    depth += 1;
                    if depth > deepest {
                        (deepest, at) = (depth, i);
                    }
                }
                Some(j + 1)
            }
        };
        match skip {
            Some(next) => i = next,
            None => break,
        }
    }
    (deepest, 1 + b[..at].iter().filter(|&&c| c == b'\n').count())
}

/// Converts URDF text; `file` names the source in errors.
pub fn parse_urdf(text: &str, file: &Path, opts: &LoadOptions) -> Result<Model, UrdfError> {
    let (depth, line) = xml_depth(text);
    if depth > MAX_XML_DEPTH {
        return Err(UrdfError {
            file: file.to_path_buf(),
            line: u32::try_from(line).unwrap_or(u32::MAX),
            element: "XML".into(),
            message: format!("elements nested {depth} deep (at most {MAX_XML_DEPTH})"),
        });
    }
    let doc = Document::parse(text).map_err(|e| {
        let pos = e.pos();
        UrdfError {
            file: file.to_path_buf(),
            line: pos.row,
            element: "XML".into(),
            message: e.to_string(),
        }
    })?;
    let cx = Ctx { file, doc: &doc };
    let robot = doc.root_element();
    if robot.tag_name().name() != "robot" {
        return Err(cx.err(
            robot,
            format!("<{}>", robot.tag_name().name()),
            "the root element must be <robot>",
        ));
    }

    // --- links and joints -------------------------------------------------------------------
    let mut links: Vec<Link> = Vec::new();
    let mut link_index: HashMap<String, usize> = HashMap::new();
    for n in robot
        .children()
        .filter(|c| c.is_element() && c.tag_name().name() == "link")
    {
        let name = n
            .attribute("name")
            .ok_or_else(|| cx.err(n, "<link>", "missing attribute 'name'"))?;
        if link_index.insert(name.to_string(), links.len()).is_some() {
            return Err(cx.err(n, format!("link '{name}'"), "duplicate link name"));
        }
        links.push(Link {
            node: n,
            name: name.to_string(),
        });
    }
    if links.is_empty() {
        return Err(cx.err(robot, "<robot>", "no <link> elements"));
    }
    let mut joints: Vec<Joint> = Vec::new();
    let mut parent_joint: Vec<Option<usize>> = vec![None; links.len()];
    let mut seen_joint_names: HashMap<String, ()> = HashMap::new();
    for n in robot
        .children()
        .filter(|c| c.is_element() && c.tag_name().name() == "joint")
    {
        let name = n
            .attribute("name")
            .ok_or_else(|| cx.err(n, "<joint>", "missing attribute 'name'"))?;
        let what = format!("joint '{name}'");
        if seen_joint_names.insert(name.to_string(), ()).is_some() {
            return Err(cx.err(n, &what, "duplicate joint name"));
        }
        let kind = n
            .attribute("type")
            .ok_or_else(|| cx.err(n, &what, "missing attribute 'type'"))?;
        match kind {
            "revolute" | "continuous" | "fixed" => {}
            "prismatic" | "floating" | "planar" => {
                return Err(cx.err(
                    n,
                    &what,
                    format!("joint type '{kind}' is not supported (revolute, continuous, fixed)"),
                ))
            }
            other => return Err(cx.err(n, &what, format!("unknown joint type '{other}'"))),
        }
        let link_of = |tag: &str| -> Result<usize, UrdfError> {
            let e = child(n, tag).ok_or_else(|| cx.err(n, &what, format!("missing <{tag}>")))?;
            let l = e
                .attribute("link")
                .ok_or_else(|| cx.err(e, format!("{what} <{tag}>"), "missing attribute 'link'"))?;
            link_index
                .get(l)
                .copied()
                .ok_or_else(|| cx.err(e, format!("{what} <{tag}>"), format!("no link named '{l}'")))
        };
        let parent = link_of("parent")?;
        let child_link = link_of("child")?;
        if let Some(other) = parent_joint[child_link] {
            return Err(cx.err(
                n,
                &what,
                format!(
                    "link '{}' already has parent joint '{}': the links do not form a tree",
                    links[child_link].name, joints[other].name
                ),
            ));
        }
        parent_joint[child_link] = Some(joints.len());
        joints.push(Joint {
            node: n,
            name: name.to_string(),
            kind: kind.to_string(),
            parent,
            child: child_link,
        });
    }
    for l in &opts.locked {
        if !joints.iter().any(|j| &j.name == l) {
            return Err(cx.err(
                robot,
                "<robot>",
                format!("locked joint '{l}' is not in the file"),
            ));
        }
    }
    let roots: Vec<usize> = (0..links.len())
        .filter(|&l| parent_joint[l].is_none())
        .collect();
    let root = match roots.as_slice() {
        [r] => *r,
        [] => {
            return Err(cx.err(
                robot,
                "<robot>",
                "every link has a parent joint: the joints form a loop",
            ))
        }
        many => {
            let names: Vec<&str> = many.iter().map(|&l| links[l].name.as_str()).collect();
            return Err(cx.err(
                robot,
                "<robot>",
                format!(
                    "several root links ({}): the links must form one tree",
                    names.join(", ")
                ),
            ));
        }
    };
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
    for (ji, j) in joints.iter().enumerate() {
        children[j.parent].push(ji);
    }

    // --- depth-first build, merging fixed joints ----------------------------------------------
    let mut bodies: Vec<BodySpec> = Vec::new();
    let mut geoms: Vec<Geom> = Vec::new();
    let mut geom_link: Vec<String> = Vec::new();
    // (link, body it belongs to, link frame pose in that body's frame)
    let mut stack: Vec<(usize, usize, DVec3, DMat3)> = Vec::new();
    let root_joint = if opts.floating {
        JointKind::Free
    } else {
        JointKind::Fixed
    };
    bodies.push(BodySpec {
        name: links[root].name.clone(),
        parent: WORLD,
        joint: root_joint,
        joint_name: links[root].name.clone(),
        pos: DVec3::ZERO,
        rot: DMat3::IDENTITY,
        inertia: RigidInertia::default(),
        dof: DofProps::default(),
    });
    stack.push((root, 0, DVec3::ZERO, DMat3::IDENTITY));
    let mut visited = vec![false; links.len()];
    // Depth-first: children are pushed in reverse so the first in the file is walked first.
    // Bodies are numbered as they are pushed, so a link's moving children are numbered in
    // reverse file order (Go2-W's hips: RR, RL, FR, FL), and saved policies depend on it.
    while let Some((li, body, pos, rot)) = stack.pop() {
        visited[li] = true;
        // A link that starts a moving body must carry mass; merged links and a welded root may not.
        let required =
            bodies[body].name == links[li].name && bodies[body].joint != JointKind::Fixed;
        let inertia = link_inertia(&cx, &links[li], required)?;
        if let Some(i) = inertia {
            // Link frame -> body frame: the inverse of (rot, pos) as a Plücker transform.
            let x = uprise_sim::spatial::Transform::from_pose(rot, pos);
            bodies[body].inertia += i.to_parent(&x);
        }
        link_geoms(&cx, &links[li], body, pos, rot, &mut geoms)?;
        geom_link.resize(geoms.len(), links[li].name.clone());
        for &ji in children[li].iter().rev() {
            let j = &joints[ji];
            let what = format!("joint '{}'", j.name);
            let (jpos, jrot) = cx.origin(j.node, &what)?;
            let cpos = pos + rot * jpos;
            let crot = rot * jrot;
            let fixed = j.kind == "fixed" || opts.locked.contains(&j.name);
            if fixed {
                stack.push((j.child, body, cpos, crot));
                continue;
            }
            let axis = match child(j.node, "axis") {
                Some(a) => cx.vec3(a, &format!("{what} <axis>"), "xyz", DVec3::X)?,
                None => DVec3::X,
            };
            if axis.length() < 1e-9 {
                return Err(cx.err(j.node, &what, "axis has zero length"));
            }
            let mut dof = DofProps::default();
            let limit = child(j.node, "limit");
            if let Some(l) = limit {
                let lw = format!("{what} <limit>");
                dof.effort = cx.float_or(l, &lw, "effort", f64::INFINITY)?;
                dof.velocity = cx.float_or(l, &lw, "velocity", f64::INFINITY)?;
                if dof.effort < 0.0 || dof.velocity < 0.0 {
                    return Err(cx.err(l, &lw, "effort and velocity limits must be >= 0"));
                }
            }
            if j.kind == "revolute" {
                let l = limit.ok_or_else(|| {
                    cx.err(j.node, &what, "a revolute joint needs <limit lower upper>")
                })?;
                let lw = format!("{what} <limit>");
                let lo = cx.float(l, &lw, "lower")?;
                let hi = cx.float(l, &lw, "upper")?;
                if lo > hi {
                    return Err(cx.err(l, &lw, format!("lower {lo} > upper {hi}")));
                }
                dof.range = Some((lo, hi));
            }
            if let Some(d) = child(j.node, "dynamics") {
                let dw = format!("{what} <dynamics>");
                dof.damping = cx.float_or(d, &dw, "damping", 0.0)?;
                dof.frictionloss = cx.float_or(d, &dw, "friction", 0.0)?;
                if dof.damping < 0.0 || dof.frictionloss < 0.0 {
                    return Err(cx.err(d, &dw, "damping and friction must be >= 0"));
                }
            }
            let nb = bodies.len();
            bodies.push(BodySpec {
                name: links[j.child].name.clone(),
                parent: body,
                joint: JointKind::Revolute {
                    axis: axis.normalize(),
                },
                joint_name: j.name.clone(),
                pos: cpos,
                rot: crot,
                inertia: RigidInertia::default(),
                dof,
            });
            stack.push((j.child, nb, DVec3::ZERO, DMat3::IDENTITY));
        }
    }
    if let Some(l) = (0..links.len()).find(|&l| !visited[l]) {
        return Err(cx.err(
            links[l].node,
            format!("link '{}'", links[l].name),
            "not reachable from the root: the joints form a loop",
        ));
    }
    // A movable body needs mass; a massless leaf would make the mass matrix singular.
    for (b, spec) in bodies.iter().enumerate() {
        let movable = spec.joint != JointKind::Fixed;
        if movable && spec.inertia.mass <= 0.0 {
            let li = link_index[&spec.name];
            return Err(cx.err(
                links[li].node,
                format!("link '{}'", spec.name),
                format!(
                    "body {b} moves but has no mass (give it an <inertial> with a positive <mass>)"
                ),
            ));
        }
    }
    // Bodies were created depth-first, so parents precede children.
    let mut model = Model::new(bodies, geoms, opts.opt);
    model.geom_link = geom_link;
    Ok(model)
}

/// The link's `<inertial>` in the link frame; `None` for a massless link allowed to be so.
fn link_inertia(cx: &Ctx, link: &Link, required: bool) -> Result<Option<RigidInertia>, UrdfError> {
    let what = format!("link '{}'", link.name);
    let Some(inertial) = child(link.node, "inertial") else {
        if required {
            return Err(cx.err(
                link.node,
                &what,
                "missing <inertial> (every moving link needs mass and inertia)",
            ));
        }
        return Ok(None);
    };
    let iw = format!("{what} <inertial>");
    let (pos, rot) = cx.origin(inertial, &iw)?;
    let mass_node =
        child(inertial, "mass").ok_or_else(|| cx.err(inertial, &iw, "missing <mass>"))?;
    let mass = cx.float(mass_node, &format!("{iw} <mass>"), "value")?;
    if mass < 0.0 {
        return Err(cx.err(
            mass_node,
            format!("{iw} <mass>"),
            format!("negative mass {mass}"),
        ));
    }
    let inode =
        child(inertial, "inertia").ok_or_else(|| cx.err(inertial, &iw, "missing <inertia>"))?;
    let w = format!("{iw} <inertia>");
    let g = |a: &str| cx.float_or(inode, &w, a, 0.0);
    let (ixx, iyy, izz, ixy, ixz, iyz) = (
        g("ixx")?,
        g("iyy")?,
        g("izz")?,
        g("ixy")?,
        g("ixz")?,
        g("iyz")?,
    );
    let i = DMat3::from_cols(
        DVec3::new(ixx, ixy, ixz),
        DVec3::new(ixy, iyy, iyz),
        DVec3::new(ixz, iyz, izz),
    );
    // Positive semi-definite, and the principal moments satisfy the triangle inequality
    // (as MuJoCo requires: no rigid body has A + B < C; a URDF that breaks it has a typo).
    let tr = ixx + iyy + izz;
    let (m1, m2, m3) = (ixx * iyy - ixy * ixy, i.determinant(), ixx);
    if mass > 0.0 && (m3 < 0.0 || m1 < -1e-15 || m2 < -1e-18 || tr < 0.0) {
        return Err(cx.err(inode, w, "inertia tensor is not positive semi-definite"));
    }
    let [a, b, c] = principal_moments(i);
    if mass > 0.0 && b + c < a - 1e-9 * tr.max(1e-12) {
        return Err(cx.err(
            inode,
            w,
            format!(
                "principal moments {a:.3e}, {b:.3e}, {c:.3e} break the triangle inequality (no rigid body has one moment above the sum of the other two)"
            ),
        ));
    }
    let i_link = rot * i * rot.transpose();
    Ok(Some(RigidInertia::from_com(mass, pos, i_link)))
}

/// Eigenvalues of a symmetric 3x3 matrix, largest first (the closed form of Smith 1961).
fn principal_moments(m: DMat3) -> [f64; 3] {
    let (a, b, c) = (m.x_axis.x, m.y_axis.y, m.z_axis.z);
    let (d, e, f) = (m.y_axis.x, m.z_axis.x, m.z_axis.y);
    let off = d * d + e * e + f * f;
    if off == 0.0 {
        let mut v = [a, b, c];
        v.sort_by(|x, y| y.total_cmp(x));
        return v;
    }
    let q = (a + b + c) / 3.0;
    let p = (((a - q).powi(2) + (b - q).powi(2) + (c - q).powi(2) + 2.0 * off) / 6.0).sqrt();
    let r = ((m - DMat3::from_diagonal(DVec3::splat(q))) * (1.0 / p))
        .determinant()
        .clamp(-2.0, 2.0)
        / 2.0;
    let phi = r.acos() / 3.0;
    let hi = q + 2.0 * p * phi.cos();
    let lo = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    [hi, 3.0 * q - hi - lo, lo]
}

/// Appends the link's collision primitives, placed in the body frame.
fn link_geoms(
    cx: &Ctx,
    link: &Link,
    body: usize,
    pos: DVec3,
    rot: DMat3,
    out: &mut Vec<Geom>,
) -> Result<(), UrdfError> {
    for (k, col) in link
        .node
        .children()
        .filter(|c| c.is_element() && c.tag_name().name() == "collision")
        .enumerate()
    {
        let what = format!("link '{}' <collision> #{}", link.name, k + 1);
        let (gpos, grot) = cx.origin(col, &what)?;
        let geo = child(col, "geometry").ok_or_else(|| cx.err(col, &what, "missing <geometry>"))?;
        let Some(shape_node) = geo.children().find(|c| c.is_element()) else {
            return Err(cx.err(geo, &what, "empty <geometry>"));
        };
        let sw = format!("{what} <{}>", shape_node.tag_name().name());
        let positive = |v: f64, n: Node| -> Result<f64, UrdfError> {
            if v > 0.0 {
                Ok(v)
            } else {
                Err(cx.err(n, &sw, "sizes must be > 0"))
            }
        };
        let shape = match shape_node.tag_name().name() {
            "box" => {
                let size = cx.vec3(shape_node, &sw, "size", DVec3::NAN)?;
                if size.is_nan() {
                    return Err(cx.err(shape_node, &sw, "missing attribute 'size'"));
                }
                if size.min_element() <= 0.0 {
                    return Err(cx.err(shape_node, &sw, "sizes must be > 0"));
                }
                Shape::Box { half: size * 0.5 }
            }
            "sphere" => Shape::Sphere {
                radius: positive(cx.float(shape_node, &sw, "radius")?, shape_node)?,
            },
            "cylinder" => Shape::Cylinder {
                radius: positive(cx.float(shape_node, &sw, "radius")?, shape_node)?,
                half_length: 0.5 * positive(cx.float(shape_node, &sw, "length")?, shape_node)?,
            },
            "capsule" => Shape::Capsule {
                radius: positive(cx.float(shape_node, &sw, "radius")?, shape_node)?,
                half_length: 0.5 * positive(cx.float(shape_node, &sw, "length")?, shape_node)?,
            },
            "mesh" => {
                // Not an error (most URDFs carry meshes), but a link left without shapes
                // falls through the ground: say which.
                eprintln!(
                    "warning: {}",
                    cx.err(
                        shape_node,
                        &sw,
                        "skipped: only box, cylinder, sphere and capsule shapes collide"
                    )
                );
                continue;
            }
            other => return Err(cx.err(shape_node, &sw, format!("unknown geometry '{other}'"))),
        };
        out.push(Geom {
            body,
            shape,
            pos: pos + rot * gpos,
            rot: rot * grot,
        });
    }
    Ok(())
}
