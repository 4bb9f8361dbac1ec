//! `uprise play`: watch recoveries. Each episode (a zero-torque drop from a random pose, then
//! the policy's 5 s) is recorded as a trajectory file, then rendered on the CPU to an
//! animated GIF and a filmstrip PNG of six key frames; `--replay FILE` renders a saved
//! trajectory again without simulating. Images are made from the trajectory in both cases,
//! so a replay gives the same bytes. With the `rerun` feature, `--rerun FILE.rrd` also writes
//! an interactive 3D recording for the Rerun viewer. See docs/play.md.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use clap::Args;
use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uprise_learn::policy::Policy;
use uprise_robot::{Robot, WheelMode};
use uprise_sim::kinematics::{fwd_position, fwd_velocity};
use uprise_sim::model::{free_pose, Options};
use uprise_sim::{step, Data, Ground, Plane, Terrain, TerrainConfig, TerrainKind};
use uprise_task::env::drop_robot;
use uprise_task::reward::TERM_NAMES;
use uprise_task::{RecoveryEnv, TaskConfig, World};

use crate::render::{self, Camera, Renderer};
use crate::trajectory::{model_fingerprint, wheel_name, ContactRecord, Frame, Header, Trajectory};

/// Arguments of `uprise play`.
#[derive(Args, Clone, Debug)]
pub struct PlayArgs {
    /// Policy file (`policy.safetensors`) or a run folder holding one. Without it every
    /// action is zero (legs hold the default pose, wheels still), or random with --random.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Uniform random actions in [-1, 1] instead of a policy.
    #[arg(long, conflicts_with = "policy")]
    pub random: bool,
    /// Robot: a built-in name or a settings file (default: the policy's robot, else go2w).
    #[arg(long)]
    pub robot: Option<String>,
    /// Wheels: active or fixed (default: the policy's, else active).
    #[arg(long)]
    pub wheels: Option<String>,
    /// Ground: flat, boxes, rough, slopes, stairs or stairs-inv.
    #[arg(long, default_value = "flat")]
    pub terrain: String,
    /// Terrain difficulty in [0, 1].
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    pub difficulty: f64,
    /// Seed of the falls and of the terrain.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Episodes to play.
    #[arg(long, default_value_t = 1, value_parser = crate::count_in::<usize>(1, 10_000))]
    pub episodes: usize,
    /// Output folder.
    #[arg(long, default_value = "play")]
    pub out: PathBuf,
    /// Render this trajectory file again instead of simulating.
    #[arg(long, conflicts_with_all = ["policy", "random"])]
    pub replay: Option<PathBuf>,
    /// Rendered frame width (pixels; the GIF and filmstrip frames are half of it).
    #[arg(long, default_value_t = 640, value_parser = frame_size)]
    pub width: usize,
    /// Rendered frame height (pixels).
    #[arg(long, default_value_t = 480, value_parser = frame_size)]
    pub height: usize,
    /// Also write a Rerun recording (.rrd) of the first episode (needs the `rerun` feature).
    #[arg(long)]
    pub rerun: Option<PathBuf>,
}

/// Who picks the actions.
pub enum Controller {
    /// Every action zero.
    Zero,
    /// Uniform in [-1, 1].
    Random(Box<ChaCha8Rng>),
    /// A trained policy's mean action; the string is its file.
    Policy(Box<Policy>, String),
}

impl Controller {
    /// What the trajectory header records.
    fn name(&self) -> String {
        match self {
            Controller::Zero => "zero".into(),
            Controller::Random(_) => "random".into(),
            Controller::Policy(p, file) => format!("{file} (iteration {})", p.meta.iteration),
        }
    }

    fn act(&mut self, obs: &[f32], out: &mut [f32]) {
        match self {
            Controller::Zero => out.iter_mut().for_each(|a| *a = 0.0),
            Controller::Random(rng) => out
                .iter_mut()
                .for_each(|a| *a = rng.random_range(-1.0f32..=1.0)),
            Controller::Policy(p, _) => p.act(obs, 1, out),
        }
    }
}

/// The ground `play` runs on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldSpec {
    /// Kind.
    pub kind: TerrainKind,
    /// Difficulty in [0, 1].
    pub difficulty: f64,
    /// Seed.
    pub seed: u64,
}

impl WorldSpec {
    /// Flat ground, or one terrain tile centred on the origin.
    pub fn build(&self) -> World {
        match self.kind {
            TerrainKind::Flat => World::Flat(Plane::flat()),
            kind => World::Terrain(Terrain::generate(
                &[kind],
                self.difficulty,
                1,
                1,
                self.seed,
                &TerrainConfig::default(),
            )),
        }
    }
}

/// Sets the control targets of `action` as the environment does without training noise
/// (legs: `s_p a + q_default`, wheels: `s_v a`) and runs one control step of physics.
fn control_step(robot: &Robot, cfg: &TaskConfig, world: &World, data: &mut Data, action: &[f32]) {
    let nl = robot.leg_dofs.len();
    let a = |k: usize| (action[k] as f64).clamp(-100.0, 100.0) as f32 as f64;
    for (k, &d) in robot.leg_dofs.iter().enumerate() {
        data.ctrl[d] = robot.leg_action_scale[k] * a(k) + robot.default_leg_pos[k];
    }
    for (k, &d) in robot.wheel_dofs.iter().enumerate() {
        data.ctrl[d] = robot.settings.wheels.action_scale * a(nl + k);
    }
    for _ in 0..cfg.episode.substeps {
        step(&robot.model, data, world);
    }
}

/// A frame of `data` at `time`.
fn frame_of(data: &Data, dt: f64, time: f64, reward: f32, terms: &[f64]) -> Frame {
    let contacts = data
        .contacts
        .iter()
        .filter(|c| c.impulse[0] > 0.0)
        .map(|c| {
            let f = (c.normal * c.impulse[0] + c.t1 * c.impulse[1] + c.t2 * c.impulse[2]) / dt;
            ContactRecord {
                point: c.point.as_vec3().to_array(),
                force: f.as_vec3().to_array(),
            }
        })
        .collect();
    Frame {
        time,
        qpos: data.qpos.iter().map(|&x| x as f32).collect(),
        reward,
        terms: terms.iter().map(|&x| x as f32).collect(),
        contacts,
    }
}

/// Simulates and records one episode: the drop as the environment's fall pool makes it
/// (zero torque, uniform random orientation and leg angles, from the drop height, until at
/// rest), recorded at the control rate, then the environment from the fallen state with
/// `ctrl` acting, without noise or randomisation.
pub fn record_episode(
    robot: &Arc<Robot>,
    world: &Arc<World>,
    spec: &WorldSpec,
    cfg: &TaskConfig,
    ctrl: &mut Controller,
    seed: u64,
    episode: usize,
) -> Result<Trajectory, String> {
    if let Controller::Policy(p, file) = ctrl {
        crate::eval::check_sizes(p, Path::new(file.as_str()), robot, cfg)?;
    }
    let model = &robot.model;
    let dt = model.opt.dt;
    let every = cfg.episode.substeps.max(1);
    let no_terms = [0.0; TERM_NAMES.len()];
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed ^ (episode as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let origin = match &**world {
        World::Flat(_) => (0.0, 0.0),
        World::Terrain(t) => {
            let (cx, cy) = t.tile_center(0);
            let s = 0.3 * t.tile_size;
            (cx + rng.random_range(-s..s), cy + rng.random_range(-s..s))
        }
    };

    // --- the drop: the environment's own fall, recorded -------------------------------------
    let mut drop: Vec<(usize, Frame)> = Vec::new();
    let mut taken = 0;
    let data = drop_robot(robot, world, cfg, origin, &mut rng, &mut |k, d| {
        if k == 0 {
            drop.clear(); // a redrawn fall starts over
        }
        taken = k;
        if k % every == 0 {
            drop.push((k, frame_of(d, dt, 0.0, 0.0, &no_terms)));
        }
    });
    if !data.is_finite() {
        return Err(uprise_task::env::unstable_robot(robot));
    }
    // The final state is the episode's first frame.
    drop.retain(|(s, _)| *s < taken);
    for (s, f) in drop.iter_mut() {
        f.time = (*s as f64 - taken as f64) * dt;
    }

    // --- the episode ------------------------------------------------------------------------
    let mut env = RecoveryEnv::new(cfg.clone(), robot.clone(), world.clone(), 1, seed ^ 0x5EED);
    env.training = false;
    env.reset();
    {
        // Start from our fall instead of the environment's own.
        let d = env.data_mut(0);
        d.qpos.copy_from_slice(&data.qpos);
        d.qvel.copy_from_slice(&data.qvel);
        d.clear_warm_start();
        fwd_position(model, d);
        fwd_velocity(model, d);
    }
    env.sync_readings(0);
    env.observe();
    let mut frames: Vec<Frame> = drop.into_iter().map(|(_, f)| f).collect();
    let drop_frames = frames.len();
    // The drop's last state (with its contacts, which the environment's copy has not).
    frames.push(frame_of(&data, dt, 0.0, 0.0, &no_terms));
    let steps = cfg.episode_steps();
    let mut actions = vec![0.0f32; env.num_actions];
    let mut result = None;
    for i in 1..=steps {
        ctrl.act(&env.obs, &mut actions);
        // The environment starts its next episode in the step that ends this one, so the
        // final state is that step run again here, on a copy.
        let before = (i == steps).then(|| env.data(0).clone());
        env.step(&actions);
        let t = i as f64 * cfg.episode.control_dt;
        let (reward, terms) = (env.rewards[0], env.term_means);
        match before {
            None => frames.push(frame_of(env.data(0), dt, t, reward, &terms)),
            Some(mut d) => {
                control_step(robot, cfg, world, &mut d, &actions);
                frames.push(frame_of(&d, dt, t, reward, &terms));
            }
        }
        if let Some((_, r)) = env.finished().next() {
            result = Some(r);
        }
    }
    let result = result.ok_or("the episode did not finish")?;
    Ok(Trajectory {
        header: Header {
            robot: robot.name.clone(),
            robot_source: String::new(),
            wheels: robot.wheels,
            model_fingerprint: format!("{:016x}", model_fingerprint(model)),
            nq: model.nq,
            terrain: spec.kind,
            difficulty: spec.difficulty,
            terrain_seed: spec.seed,
            dt: cfg.episode.control_dt,
            drop_frames,
            term_names: TERM_NAMES.iter().map(|s| s.to_string()).collect(),
            controller: ctrl.name(),
            seed,
            episode,
            success: result.success,
            episode_return: result.ret,
        },
        frames,
    })
}

// --- key frames -----------------------------------------------------------------------------

/// The six stages of the filmstrip.
pub const STAGES: [&str; 6] = [
    "drop",
    "first contact",
    "turning over",
    "rising",
    "standing",
    "final",
];

/// Uprightness above which (with the height) a frame counts as standing: the base's z axis
/// within about 25 degrees of vertical.
const UPRIGHT: f64 = 0.9;

/// One filmstrip frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeyFrame {
    /// Stage name (of [`STAGES`]).
    pub stage: &'static str,
    /// Frame index.
    pub frame: usize,
    /// Whether the stage's rule was met (otherwise the frame is the rule's fallback).
    pub reached: bool,
}

/// Base height above the ground and uprightness (world z of the base's z axis, 1 upright,
/// -1 upside down) of a frame.
fn base_state(f: &Frame, world: &World) -> (f64, f64) {
    let q: Vec<f64> = f.qpos[..7].iter().map(|&x| x as f64).collect();
    let (p, rot) = free_pose(&q);
    let (g, _) = world.height_normal(p.x, p.y);
    (p.z - g, (rot.normalize() * DVec3::Z).z)
}

/// Picks the filmstrip's frames by these rules (each at or after the one before):
/// 1. drop: the first frame (the release, in the air);
/// 2. first contact: the first frame with a contact carrying force;
/// 3. turning over: the first frame of the policy's part where the uprightness has covered
///    half of its way from the episode's start to its highest value;
/// 4. rising: the first frame from there where the base height times the uprightness has
///    covered half of its way to its highest value after it;
/// 5. standing: the first frame from which the robot stands (base above the success
///    height, uprightness at least 0.9) to the end; if it never does, the frame closest to
///    standing (largest height x uprightness) after rising, marked not reached;
/// 6. final: the last frame.
pub fn key_frames(traj: &Trajectory, world: &World, success_height: f64) -> [KeyFrame; 6] {
    let n = traj.frames.len();
    let last = n - 1;
    let s: Vec<(f64, f64)> = traj.frames.iter().map(|f| base_state(f, world)).collect();
    let e0 = traj.header.drop_frames.min(last);
    let contact = traj.frames.iter().position(|f| !f.contacts.is_empty());
    let first_contact = contact.unwrap_or(e0);
    let u_start = s[e0].1;
    let u_max = s[e0..].iter().map(|x| x.1).fold(f64::MIN, f64::max);
    let turn = (e0..n)
        .find(|&i| s[i].1 >= 0.5 * (u_start + u_max))
        .unwrap_or(e0)
        .max(first_contact);
    // Rising is read on height x uprightness: a robot that rears up on two legs before it
    // turns over has its base high at the turn, but not the height of standing.
    let lift = |i: usize| s[i].0 * s[i].1.max(0.0);
    let lift_turn = lift(turn);
    let lift_max = (turn..n).map(lift).fold(f64::MIN, f64::max);
    let rise = (turn..n)
        .find(|&i| lift(i) >= 0.5 * (lift_turn + lift_max))
        .unwrap_or(turn);
    let standing = |i: usize| s[i].0 > success_height && s[i].1 >= UPRIGHT;
    let mut stand_from = None;
    for i in (rise..n).rev() {
        if !standing(i) {
            break;
        }
        stand_from = Some(i);
    }
    let (stand, stood) = match stand_from {
        Some(i) => (i, true),
        None => {
            let best = (rise..n)
                .max_by(|&a, &b| lift(a).total_cmp(&lift(b)))
                .unwrap_or(rise);
            (best, false)
        }
    };
    let u_turned = u_max - u_start > 0.3;
    [
        (0, true),
        (first_contact, contact.is_some()),
        (turn, u_turned),
        (rise, lift_max - lift_turn > 0.05),
        (stand, stood),
        (last, true),
    ]
    .iter()
    .zip(STAGES)
    .map(|(&(frame, reached), stage)| KeyFrame {
        stage,
        frame,
        reached,
    })
    .collect::<Vec<_>>()
    .try_into()
    .expect("six stages")
}

// --- images ---------------------------------------------------------------------------------

/// An RGB image.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width (pixels).
    pub width: usize,
    /// Height (pixels).
    pub height: usize,
    /// RGB rows, top to bottom.
    pub rgb: Vec<u8>,
}

/// Everything `play` draws of one trajectory.
pub struct Rendered {
    /// The animated GIF file's bytes.
    pub gif: Vec<u8>,
    /// The filmstrip.
    pub filmstrip: Image,
    /// Its frames.
    pub keys: [KeyFrame; 6],
    /// Frames rendered, and mean time per frame (ms) at full size.
    pub frames_rendered: usize,
    /// See `frames_rendered`.
    pub ms_per_frame: f64,
}

/// Renders frames of a trajectory, reusing one renderer and one `Data`.
struct FrameRenderer<'a> {
    robot: &'a Robot,
    world: &'a World,
    renderer: Renderer,
    data: Data,
    extent: f64,
    small: Vec<u8>,
    count: usize,
    seconds: f64,
}

impl<'a> FrameRenderer<'a> {
    fn new(robot: &'a Robot, world: &'a World, width: usize, height: usize) -> Self {
        FrameRenderer {
            robot,
            world,
            renderer: Renderer::for_robot(robot, width, height),
            data: Data::new(&robot.model),
            extent: render::robot_extent(robot),
            small: Vec::new(),
            count: 0,
            seconds: 0.0,
        }
    }

    /// Renders frame `f` and returns it at half size.
    fn half(&mut self, f: &Frame) -> Image {
        for (d, &s) in self.data.qpos.iter_mut().zip(&f.qpos) {
            *d = s as f64;
        }
        let t = Instant::now();
        fwd_position(&self.robot.model, &mut self.data);
        let base = self.data.xpos[self.robot.base_body];
        let (g, _) = self.world.height_normal(base.x, base.y);
        let cam = Camera::follow(base, g, self.robot.settings.standing_height, self.extent);
        self.renderer
            .render(&self.data.xpos, &self.data.xrot, self.world, &cam);
        self.seconds += t.elapsed().as_secs_f64();
        self.count += 1;
        let (w, h) = (self.renderer.width, self.renderer.height);
        render::downsample2(&self.renderer.rgb, w, h, &mut self.small);
        Image {
            width: w / 2,
            height: h / 2,
            rgb: self.small.clone(),
        }
    }
}

/// `"-1.24 s"`.
fn time_label(t: f64) -> String {
    // Avoid "-0.00".
    let t = if t.abs() < 0.005 { 0.0 } else { t };
    format!("{t:.2} s")
}

/// A frame size the renderer takes: even (the GIF and the filmstrip halve frames) and in
/// `64..=8192` pixels.
fn frame_size_ok(n: usize) -> bool {
    n.is_multiple_of(2) && (64..=8192).contains(&n)
}

/// `--width` and `--height`, checked when the flag is read rather than after an episode was
/// simulated.
pub fn frame_size(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("'{s}' is not a whole number"))?;
    if !frame_size_ok(n) {
        return Err(format!("{n}: use an even size in 64..=8192"));
    }
    Ok(n)
}

/// Renders the GIF and the filmstrip of `traj` at `width x height` (halved in the outputs).
pub fn render_trajectory(
    traj: &Trajectory,
    robot: &Robot,
    world: &World,
    width: usize,
    height: usize,
) -> Result<Rendered, String> {
    if !frame_size_ok(width) || !frame_size_ok(height) {
        return Err(format!(
            "frame size {width}x{height}: use even sizes in 64..=8192"
        ));
    }
    if traj.frames.is_empty() {
        return Err("the trajectory has no frames".into());
    }
    let mut fr = FrameRenderer::new(robot, world, width, height);
    let keys = key_frames(traj, world, robot.settings.success_height);

    // --- GIF: every frame 40 ms apart or the nearest spacing the frames allow ---------------
    let stride = ((0.04 / traj.header.dt).round() as usize).max(1);
    let delay = ((stride as f64 * traj.header.dt * 100.0).round() as u16).max(2);
    let (gw, gh) = (width / 2, height / 2);
    let palette = gif_palette();
    let mut gif_bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut gif_bytes, gw as u16, gh as u16, &palette)
            .map_err(|e| e.to_string())?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(|e| e.to_string())?;
        let mut indices = vec![0u8; gw * gh];
        let mut prev: Option<Vec<u8>> = None;
        let mut k = 0;
        while k < traj.frames.len() {
            let f = &traj.frames[k];
            let mut img = fr.half(f);
            let phase = if k < traj.header.drop_frames {
                "drop"
            } else {
                "policy"
            };
            caption(
                &mut img,
                6,
                6,
                &format!("t {}  {phase}", time_label(f.time)),
            );
            quantize(&img, &mut indices);
            let frame = match &prev {
                None => gif::Frame {
                    width: gw as u16,
                    height: gh as u16,
                    delay,
                    buffer: std::borrow::Cow::Borrowed(&indices),
                    ..gif::Frame::default()
                },
                Some(p) => changed_rect(p, &indices, gw, gh, delay),
            };
            enc.write_frame(&frame).map_err(|e| e.to_string())?;
            match &mut prev {
                Some(p) => p.copy_from_slice(&indices),
                None => prev = Some(indices.clone()),
            }
            // Always end on the last frame.
            k = if k + 1 < traj.frames.len() && k + stride >= traj.frames.len() {
                traj.frames.len() - 1
            } else {
                k + stride
            };
        }
    }

    // --- filmstrip: 3 x 2 tiles under a title line ------------------------------------------
    let (tw, th) = (gw, gh);
    let (gap, title_h, cap_h, scale) = (6usize, 30usize, 40usize, 2usize);
    let sw = 3 * tw + 4 * gap;
    let sh = title_h + 2 * (th + cap_h) + 2 * gap;
    let mut strip = Image {
        width: sw,
        height: sh,
        rgb: [34u8, 36, 40].repeat(sw * sh),
    };
    let h = &traj.header;
    let terrain = if h.terrain == TerrainKind::Flat {
        "flat".to_string()
    } else {
        format!("{} {:.2}", h.terrain.name(), h.difficulty)
    };
    let controller = short_controller(&h.controller);
    let title = format!(
        "{}  {terrain}  seed {}  ep {}  {}  {}",
        h.robot,
        h.seed,
        h.episode,
        controller,
        if h.success {
            "recovered"
        } else {
            "not recovered"
        }
    );
    // Text at scale 2 where it fits (the title across the strip, each caption under its
    // tile), else at 1: a 320-pixel-wide play's captions ran into their neighbours.
    let fit = |width_at_1: usize, room: usize| if width_at_1 * scale <= room { scale } else { 1 };
    render::draw_text(
        &mut strip.rgb,
        sw,
        sh,
        gap,
        8,
        &title,
        fit(render::text_width(&title, 1), sw - 2 * gap),
        [235, 235, 235],
    );
    let captions: Vec<(String, String)> = keys
        .iter()
        .enumerate()
        .map(|(k, key)| {
            (
                format!("{} {}", k + 1, key.stage),
                format!("t = {}", time_label(traj.frames[key.frame].time)),
            )
        })
        .collect();
    let widest = keys
        .iter()
        .zip(&captions)
        .map(|(key, (name, t))| {
            let t_line = render::text_width(t, 1)
                + if key.reached {
                    0
                } else {
                    12 + render::text_width("not reached", 1)
                };
            render::text_width(name, 1).max(t_line)
        })
        .max()
        .unwrap_or(0);
    let cs = fit(widest, tw);
    for (k, key) in keys.iter().enumerate() {
        let (col, row) = (k % 3, k / 3);
        let x0 = gap + col * (tw + gap);
        let y0 = title_h + row * (th + cap_h + gap);
        let img = fr.half(&traj.frames[key.frame]);
        for y in 0..th {
            let dst = 3 * ((y0 + y) * sw + x0);
            strip.rgb[dst..dst + 3 * tw].copy_from_slice(&img.rgb[3 * y * tw..3 * (y + 1) * tw]);
        }
        let (name, t) = &captions[k];
        render::draw_text(
            &mut strip.rgb,
            sw,
            sh,
            x0,
            y0 + th + 5,
            name,
            cs,
            [235, 235, 235],
        );
        render::draw_text(
            &mut strip.rgb,
            sw,
            sh,
            x0,
            y0 + th + 22,
            t,
            cs,
            [235, 235, 235],
        );
        if !key.reached {
            let x = x0 + render::text_width(t, cs) + 12 * cs;
            let grey = [150, 150, 150];
            render::draw_text(
                &mut strip.rgb,
                sw,
                sh,
                x,
                y0 + th + 22,
                "not reached",
                cs,
                grey,
            );
        }
    }
    Ok(Rendered {
        gif: gif_bytes,
        filmstrip: strip,
        keys,
        frames_rendered: fr.count,
        ms_per_frame: 1e3 * fr.seconds / fr.count.max(1) as f64,
    })
}

/// Palette index the GIF frames use for "unchanged": outside the colour cube.
const TRANSPARENT: u8 = 255;

/// A GIF frame drawn over the previous one: the bounding box of the pixels that changed,
/// unchanged pixels inside it transparent (static backgrounds then cost almost nothing).
fn changed_rect(prev: &[u8], cur: &[u8], w: usize, h: usize, delay: u16) -> gif::Frame<'static> {
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
    for y in 0..h {
        for x in 0..w {
            if prev[y * w + x] != cur[y * w + x] {
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x);
                y1 = y1.max(y);
            }
        }
    }
    if x0 > x1 {
        // Nothing changed: one transparent pixel.
        (x0, y0, x1, y1) = (0, 0, 0, 0);
    }
    let mut buf = Vec::with_capacity((x1 - x0 + 1) * (y1 - y0 + 1));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let i = y * w + x;
            buf.push(if prev[i] == cur[i] {
                TRANSPARENT
            } else {
                cur[i]
            });
        }
    }
    gif::Frame {
        left: x0 as u16,
        top: y0 as u16,
        width: (x1 - x0 + 1) as u16,
        height: (y1 - y0 + 1) as u16,
        delay,
        dispose: gif::DisposalMethod::Keep,
        transparent: Some(TRANSPARENT),
        buffer: std::borrow::Cow::Owned(buf),
        ..gif::Frame::default()
    }
}

/// The controller for a title: a policy as its run folder (or file name) and iteration.
fn short_controller(c: &str) -> String {
    let (file, rest) = c.split_at(c.find(" (").unwrap_or(c.len()));
    let p = Path::new(file);
    let name = match p.file_name().and_then(|n| n.to_str()) {
        Some("policy.safetensors") => p.parent().and_then(|d| d.file_name()),
        _ => p.file_name(),
    };
    let name = name.and_then(|n| n.to_str()).unwrap_or(file);
    format!("{name}{rest}")
}

/// White text with a dark outline at `(x, y)`.
fn caption(img: &mut Image, x: usize, y: usize, text: &str) {
    for (dx, dy) in [(0, 1), (2, 1), (1, 0), (1, 2)] {
        render::draw_text(
            &mut img.rgb,
            img.width,
            img.height,
            x + dx,
            y + dy,
            text,
            1,
            [20, 20, 20],
        );
    }
    render::draw_text(
        &mut img.rgb,
        img.width,
        img.height,
        x + 1,
        y + 1,
        text,
        1,
        [255, 255, 255],
    );
}

/// Levels of the GIF palette per channel (6 x 7 x 6 = 252 colours).
const LEVELS: [usize; 3] = [6, 7, 6];

/// The GIF's global palette: an RGB cube of [`LEVELS`], padded to 256 entries.
fn gif_palette() -> Vec<u8> {
    let mut p = Vec::with_capacity(256 * 3);
    for r in 0..LEVELS[0] {
        for g in 0..LEVELS[1] {
            for b in 0..LEVELS[2] {
                for (v, l) in [(r, LEVELS[0]), (g, LEVELS[1]), (b, LEVELS[2])] {
                    p.push((v * 255 / (l - 1)) as u8);
                }
            }
        }
    }
    p.resize(256 * 3, 0);
    p
}

/// Palette indices of `img` with 4x4 ordered (Bayer) dithering: smooth shading survives the
/// 252 colours, and the result depends on nothing but the pixels.
fn quantize(img: &Image, out: &mut [u8]) {
    const BAYER: [[u8; 4]; 4] = [[0, 8, 2, 10], [12, 4, 14, 6], [3, 11, 1, 9], [15, 7, 13, 5]];
    for y in 0..img.height {
        for x in 0..img.width {
            let t = (BAYER[y % 4][x % 4] as f32 + 0.5) / 16.0;
            let i = y * img.width + x;
            let mut idx = 0;
            for (c, &l) in LEVELS.iter().enumerate() {
                let v = img.rgb[3 * i + c] as f32 / 255.0 * (l - 1) as f32;
                let q = ((v + t - 0.5).round() as usize).min(l - 1);
                idx = idx * l + q;
            }
            out[i] = idx as u8;
        }
    }
}

// --- the command ----------------------------------------------------------------------------

/// Parses `active` / `fixed`.
fn parse_wheels(s: &str) -> Result<WheelMode, String> {
    match s {
        "active" => Ok(WheelMode::Active),
        "fixed" => Ok(WheelMode::Fixed),
        _ => Err(format!("--wheels must be active or fixed, not '{s}'")),
    }
}

/// Writes the GIF, the filmstrip and (when given) the trajectory of one episode as
/// `DIR/STEM.gif`, `DIR/STEM-filmstrip.png`, `DIR/STEM.traj`; returns the rendering.
fn write_outputs(
    out: &Path,
    stem: &str,
    traj: &Trajectory,
    robot: &Robot,
    world: &World,
    args: &PlayArgs,
    save_traj: bool,
) -> Result<Rendered, Box<dyn std::error::Error>> {
    let r = render_trajectory(traj, robot, world, args.width, args.height)?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let gif_path = out.join(format!("{stem}.gif"));
    std::fs::write(&gif_path, &r.gif).map_err(|e| format!("{}: {e}", gif_path.display()))?;
    let png_path = out.join(format!("{stem}-filmstrip.png"));
    let f = &r.filmstrip;
    crate::terrain_cmd::write_png(
        &png_path,
        f.width as u32,
        f.height as u32,
        &f.rgb,
        "uprise play",
    )?;
    let mut written = vec![gif_path, png_path];
    if save_traj {
        let p = out.join(format!("{stem}.traj"));
        traj.save(&p)?;
        written.push(p);
    }
    let keys: Vec<String> = r
        .keys
        .iter()
        .map(|k| {
            format!(
                "{} {}{}",
                k.stage,
                time_label(traj.frames[k.frame].time),
                if k.reached { "" } else { " (not reached)" }
            )
        })
        .collect();
    println!(
        "  {} frames rendered at {}x{}, {:.1} ms per frame; key frames: {}",
        r.frames_rendered,
        args.width,
        args.height,
        r.ms_per_frame,
        keys.join(", ")
    );
    // A replay remaking images in place writes them to a scratch folder first.
    let shown = |p: &Path| match p.file_name() {
        Some(f)
            if out
                .file_name()
                .is_some_and(|d| d.to_string_lossy().starts_with(".replay-")) =>
        {
            out.parent().unwrap_or(out).join(f)
        }
        _ => p.to_path_buf(),
    };
    for p in written {
        println!("  -> {}", shown(&p).display());
    }
    Ok(r)
}

/// Runs `uprise play`.
pub fn run(args: PlayArgs) -> Result<(), Box<dyn std::error::Error>> {
    #[cfg(not(feature = "rerun"))]
    if args.rerun.is_some() {
        return Err(
            "this uprise was built without Rerun support: build it with \
                    `cargo build --release -p uprise --features rerun`"
                .into(),
        );
    }
    // The folder is made when the first episode's files are written: bad input leaves none.
    if args.out.exists() && !args.out.is_dir() {
        return Err(format!("{}: not a folder", args.out.display()).into());
    }
    if let Some(rrd) = &args.rerun {
        // Rerun's files open with "RRF".
        crate::check_replaceable(rrd, "--rerun", "a Rerun recording", |h| {
            h.starts_with(b"RRF")
        })?;
    }
    if let Some(file) = &args.replay {
        return replay(file, &args);
    }
    let names: Vec<&str> = TerrainKind::ALL.iter().map(|k| k.name()).collect();
    let kind = TerrainKind::parse(&args.terrain)
        .ok_or_else(|| format!("unknown terrain '{}': use one of {names:?}", args.terrain))?;
    if !(0.0..=1.0).contains(&args.difficulty) {
        return Err(format!("--difficulty must be in [0, 1], got {}", args.difficulty).into());
    }
    let policy = match &args.policy {
        Some(p) => {
            let file = crate::eval::policy_file(p);
            Some((Policy::load(&file)?, file))
        }
        None => None,
    };
    let (robot, robot_name, wheels, cfg) = match &policy {
        Some((p, file)) => {
            if let Some(w) = &args.wheels {
                if parse_wheels(w)? != p.meta.wheels {
                    return Err(format!(
                        "{} was trained with {} wheels",
                        file.display(),
                        wheel_name(p.meta.wheels)
                    )
                    .into());
                }
            }
            // As in `eval`, --robot may name another settings file than the one the policy
            // records (a run's copy that this checkout lacks); the policy's observation and
            // action sizes are checked against the robot before the first step.
            let name = args.robot.clone().unwrap_or_else(|| p.meta.robot.clone());
            let robot = crate::eval::policy_robot(p, file, args.robot.as_deref(), p.meta.wheels)?;
            // The sizes now, before anything is printed.
            crate::eval::check_sizes(p, file, &robot, &p.meta.task)?;
            (robot, name, p.meta.wheels, p.meta.task.clone())
        }
        None => {
            let wheels = args
                .wheels
                .as_deref()
                .map(parse_wheels)
                .transpose()?
                .unwrap_or_default();
            let name = args.robot.clone().unwrap_or_else(|| "go2w".into());
            let robot = Robot::load(&name, wheels, Options::default())?;
            (robot, name, wheels, TaskConfig::default())
        }
    };
    let robot = Arc::new(robot);
    let spec = WorldSpec {
        kind,
        difficulty: args.difficulty,
        seed: args.seed,
    };
    let world = Arc::new(spec.build());
    let mut ctrl = match policy {
        Some((p, file)) => Controller::Policy(Box::new(p), file.display().to_string()),
        None if args.random => {
            Controller::Random(Box::new(ChaCha8Rng::seed_from_u64(args.seed ^ 0xACE)))
        }
        None => Controller::Zero,
    };
    println!(
        "uprise play: {} ({} wheels) on {}, {} episode(s), actions: {} -> {}",
        robot.name,
        wheel_name(wheels),
        kind.name(),
        args.episodes,
        ctrl.name(),
        args.out.display()
    );
    // Files of an earlier play in the same folder are kept: numbering goes on after them.
    let first = next_episode_number(&args.out);
    if first > 0 {
        println!(
            "{} holds episodes up to {:03}: these are numbered from {first:03}",
            args.out.display(),
            first - 1
        );
    }
    for ep in 0..args.episodes {
        let t = Instant::now();
        let mut traj = record_episode(&robot, &world, &spec, &cfg, &mut ctrl, args.seed, ep)?;
        traj.header.robot_source = robot_name.clone();
        // The episode's number within its seed (what reproduces it), and its file's where
        // the two differ.
        let file_no = if first > 0 {
            format!(" (episode-{:03})", first + ep)
        } else {
            String::new()
        };
        println!(
            "episode {ep}{file_no}: {} (return {:.1}), drop {:.2} s, simulated in {:.1} s",
            if traj.header.success {
                "recovered"
            } else {
                "not recovered"
            },
            traj.header.episode_return,
            -traj.frames[0].time,
            t.elapsed().as_secs_f64()
        );
        let stem = format!("episode-{:03}", first + ep);
        write_outputs(&args.out, &stem, &traj, &robot, &world, &args, true)?;
        #[cfg(feature = "rerun")]
        if ep == 0 {
            if let Some(rrd) = &args.rerun {
                rrd::write(&traj, &robot, &world, rrd)?;
                println!("  -> {}", rrd.display());
            }
        }
    }
    Ok(())
}

/// One past the highest `episode-NNN` that a file in `dir` is named for (0 if none).
fn next_episode_number(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            let digits: String = name
                .strip_prefix("episode-")?
                .chars()
                .take_while(|c| c.is_ascii_digit())
                .collect();
            digits.parse::<usize>().ok().map(|n| n + 1)
        })
        .max()
        .unwrap_or(0)
}

/// `play --replay FILE`: renders a saved trajectory without simulating.
fn replay(file: &Path, args: &PlayArgs) -> Result<(), Box<dyn std::error::Error>> {
    let traj = Trajectory::load(file)?;
    let h = &traj.header;
    let source = args.robot.clone().unwrap_or_else(|| {
        if h.robot_source.is_empty() {
            h.robot.clone()
        } else {
            h.robot_source.clone()
        }
    });
    let wheels = match &args.wheels {
        Some(w) => parse_wheels(w)?,
        None => h.wheels,
    };
    let robot = Robot::load(&source, wheels, Options::default())
        .map_err(|e| format!("{}: cannot load its robot: {e}", file.display()))?;
    traj.check_robot(&robot, file)?;
    let world = WorldSpec {
        kind: h.terrain,
        difficulty: h.difficulty,
        seed: h.terrain_seed,
    }
    .build();
    let stem = file
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("replay")
        .to_string();
    println!(
        "uprise play --replay {}: {} on {}, {} frames, {}",
        file.display(),
        h.robot,
        h.terrain.name(),
        traj.frames.len(),
        if h.success {
            "recovered"
        } else {
            "not recovered"
        }
    );
    // A replay writes the file's own names. Where images of those names are there already
    // (the play that recorded it), they may only be remade bit for bit: other images (another
    // size) are refused, and the earlier ones stay.
    let names = [format!("{stem}.gif"), format!("{stem}-filmstrip.png")];
    if names.iter().any(|n| args.out.join(n).exists()) {
        let scratch = args.out.join(format!(".replay-{}", std::process::id()));
        let made = write_outputs(&scratch, &stem, &traj, &robot, &world, args, false);
        let differs = names.iter().find(|n| {
            let (old, new) = (args.out.join(n), scratch.join(n));
            old.exists() && std::fs::read(&old).ok() != std::fs::read(&new).ok()
        });
        let moved = match (&made, differs) {
            (Ok(_), None) => names
                .iter()
                .try_for_each(|n| std::fs::rename(scratch.join(n), args.out.join(n)))
                .map_err(|e| format!("{}: {e}", args.out.display())),
            (Ok(_), Some(n)) => Err(format!(
                "{}: already there with other pixels (another size, or another file's); choose another --out",
                args.out.join(n).display()
            )),
            (Err(e), _) => Err(e.to_string()),
        };
        std::fs::remove_dir_all(&scratch).ok();
        moved?;
    } else {
        write_outputs(&args.out, &stem, &traj, &robot, &world, args, false)?;
    }
    #[cfg(feature = "rerun")]
    if let Some(rrd) = &args.rerun {
        rrd::write(&traj, &robot, &world, rrd)?;
        println!("  -> {}", rrd.display());
    }
    Ok(())
}

/// The Rerun recording (feature `rerun`): the bodies' collision shapes with their poses over
/// time, contact forces as arrows, reward terms and the base's height and uprightness as
/// time series, on the timeline `time` (s, negative during the drop).
#[cfg(feature = "rerun")]
mod rrd {
    use super::*;
    use glam::{DMat3, DQuat};
    use uprise_sim::Shape;

    /// What the `rerun` crate's prelude gathers: the SDK (`re_sdk`) and the archetypes,
    /// components and datatypes it logs.
    mod rerun {
        pub use ::rerun::*;
        pub use re_sdk_types::archetypes::*;
        pub use re_sdk_types::components::{Color, FillMode};
        pub use re_sdk_types::datatypes::{Quaternion, Rgba32};
    }

    /// Newtons per metre of the contact-force arrows.
    const FORCE_SCALE: f32 = 0.004;

    fn color(c: glam::Vec3) -> rerun::Color {
        let c = (c.clamp(glam::Vec3::ZERO, glam::Vec3::ONE) * 255.0).round();
        rerun::Color::from_rgb(c.x as u8, c.y as u8, c.z as u8)
    }

    fn quat(r: DMat3) -> rerun::Quaternion {
        let q = DQuat::from_mat3(&r).normalize();
        rerun::Quaternion::from_xyzw([q.x as f32, q.y as f32, q.z as f32, q.w as f32])
    }

    fn v3(v: DVec3) -> [f32; 3] {
        v.as_vec3().to_array()
    }

    /// Writes `traj` as a Rerun recording at `path`.
    pub fn write(
        traj: &Trajectory,
        robot: &Robot,
        world: &World,
        path: &Path,
    ) -> Result<(), Box<dyn std::error::Error>> {
        let rec = rerun::RecordingStreamBuilder::new("uprise_play").save(path)?;
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
        let grey = rerun::Color::from_rgb(150, 146, 138);
        match world {
            World::Flat(_) => rec.log_static(
                "world/ground",
                &rerun::Boxes3D::from_centers_and_half_sizes(
                    [[0.0, 0.0, -0.005]],
                    [[8.0, 8.0, 0.005]],
                )
                .with_fill_mode(rerun::FillMode::Solid)
                .with_colors([grey]),
            )?,
            World::Terrain(t) => {
                let hf = &t.field;
                let pos: Vec<[f32; 3]> = (0..hf.ny)
                    .flat_map(|j| {
                        (0..hf.nx).map(move |i| {
                            [
                                (hf.x0 + i as f64 * hf.spacing) as f32,
                                (hf.y0 + j as f64 * hf.spacing) as f32,
                                hf.heights()[j * hf.nx + i] as f32,
                            ]
                        })
                    })
                    .collect();
                let nx = hf.nx as u32;
                let mut tris = Vec::new();
                for j in 0..hf.ny as u32 - 1 {
                    for i in 0..nx - 1 {
                        let a = j * nx + i;
                        // The simulator's split: (00, 10, 11) and (00, 11, 01).
                        tris.push([a, a + 1, a + nx + 1]);
                        tris.push([a, a + nx + 1, a + nx]);
                    }
                }
                rec.log_static(
                    "world/ground",
                    &rerun::Mesh3D::new(pos)
                        .with_triangle_indices(tris)
                        .with_albedo_factor(rerun::Rgba32::from_rgb(150, 146, 138)),
                )?;
            }
        }
        // The shapes, once, in their bodies' frames.
        let model = &robot.model;
        let colors = render::robot_colors(robot);
        for (k, g) in model.geoms.iter().enumerate() {
            let ent = format!("world/robot/{}/geom{k}", model.body_name[g.body]);
            rec.log_static(
                ent.as_str(),
                &rerun::Transform3D::from_translation_rotation(v3(g.pos), quat(g.rot)),
            )?;
            let c = color(colors[k]);
            let solid = rerun::FillMode::Solid;
            match g.shape {
                Shape::Box { half } => rec.log_static(
                    ent.as_str(),
                    &rerun::Boxes3D::from_half_sizes([v3(half)])
                        .with_fill_mode(solid)
                        .with_colors([c]),
                )?,
                Shape::Sphere { radius } => rec.log_static(
                    ent.as_str(),
                    &rerun::Ellipsoids3D::from_radii([radius as f32])
                        .with_fill_mode(solid)
                        .with_colors([c]),
                )?,
                Shape::Cylinder {
                    radius,
                    half_length,
                } => rec.log_static(
                    ent.as_str(),
                    &rerun::Cylinders3D::from_lengths_and_radii(
                        [2.0 * half_length as f32],
                        [radius as f32],
                    )
                    .with_fill_mode(solid)
                    .with_colors([c]),
                )?,
                Shape::Capsule {
                    radius,
                    half_length,
                } => rec.log_static(
                    ent.as_str(),
                    // Rerun's capsule runs from its origin along +z: centre it.
                    &rerun::Capsules3D::from_lengths_and_radii(
                        [2.0 * half_length as f32],
                        [radius as f32],
                    )
                    .with_translations([[0.0, 0.0, -half_length as f32]])
                    .with_fill_mode(solid)
                    .with_colors([c]),
                )?,
            }
        }
        let mut data = Data::new(model);
        let names = &traj.header.term_names;
        for f in &traj.frames {
            // Nanoseconds, not `set_duration_secs`: the drop's frames have negative times,
            // which a `std::time::Duration` cannot hold.
            rec.set_time(
                "time",
                rerun::TimeCell::from_duration_nanos((f.time * 1e9).round() as i64),
            );
            for (d, &s) in data.qpos.iter_mut().zip(&f.qpos) {
                *d = s as f64;
            }
            fwd_position(model, &mut data);
            for b in 0..model.nbody() {
                let ent = format!("world/robot/{}", model.body_name[b]);
                rec.log(
                    ent.as_str(),
                    &rerun::Transform3D::from_translation_rotation(
                        v3(data.xpos[b]),
                        quat(data.xrot[b]),
                    ),
                )?;
            }
            let origins: Vec<[f32; 3]> = f.contacts.iter().map(|c| c.point).collect();
            let vectors: Vec<[f32; 3]> = f
                .contacts
                .iter()
                .map(|c| c.force.map(|x| x * FORCE_SCALE))
                .collect();
            rec.log(
                "world/contacts",
                &rerun::Arrows3D::from_vectors(vectors)
                    .with_origins(origins)
                    .with_colors([rerun::Color::from_rgb(220, 40, 40)]),
            )?;
            for (name, &v) in names.iter().zip(&f.terms) {
                rec.log(
                    format!("reward/{name}").as_str(),
                    &rerun::Scalars::single(v as f64),
                )?;
            }
            rec.log("reward/total", &rerun::Scalars::single(f.reward as f64))?;
            let (h, u) = base_state(f, world);
            rec.log("state/base_height", &rerun::Scalars::single(h))?;
            rec.log("state/uprightness", &rerun::Scalars::single(u))?;
        }
        rec.flush_blocking()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A short task so that tests run quickly: 1 s drop (at most 2 s), 1.5 s episode.
    fn short_task() -> TaskConfig {
        let mut cfg = TaskConfig::default();
        cfg.episode.drop_s = 1.0;
        cfg.episode.drop_max_s = 2.0;
        cfg.episode.episode_s = 1.5;
        cfg
    }

    fn setup(kind: TerrainKind) -> (Arc<Robot>, Arc<World>, WorldSpec) {
        let robot = Arc::new(Robot::load("go2w", WheelMode::Active, Options::default()).unwrap());
        let spec = WorldSpec {
            kind,
            difficulty: 0.4,
            seed: 2,
        };
        (robot, Arc::new(spec.build()), spec)
    }

    fn args(out: &Path) -> PlayArgs {
        PlayArgs {
            policy: None,
            random: true,
            robot: None,
            wheels: None,
            terrain: "flat".into(),
            difficulty: 0.5,
            seed: 4,
            episodes: 1,
            out: out.to_path_buf(),
            replay: None,
            width: 320,
            height: 240,
            rerun: None,
        }
    }

    #[test]
    fn key_frames_of_a_recovery_that_rears_up_before_it_turns_over() {
        // A KYON episode (`policies/kyon-ed`, seed 3, episode 3; the README's filmstrip until
        // the seventeenth session): the robot rears up on its rear legs (base high, body
        // vertical) and then falls forward onto its wheels and stands. Every stage is
        // reached, in order, and "rising" comes after "turning over".
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let traj = Trajectory::load(&root.join("tests/fixtures/kyon-rears-up.traj")).unwrap();
        let world = Arc::new(
            WorldSpec {
                kind: TerrainKind::Flat,
                difficulty: 0.5,
                seed: 0,
            }
            .build(),
        );
        let keys = key_frames(&traj, &world, 0.42);
        for k in &keys {
            assert!(k.reached, "{} not reached: {keys:?}", k.stage);
        }
        for w in keys.windows(2) {
            assert!(w[0].frame <= w[1].frame, "out of order: {keys:?}");
        }
        let (_, up_rise) = base_state(&traj.frames[keys[3].frame], &world);
        assert!(
            up_rise > 0.5,
            "rising frame with the body at uprightness {up_rise}"
        );
    }

    #[test]
    fn titles_name_a_policy_by_its_run() {
        assert_eq!(
            short_controller("runs/go2w-a/policy.safetensors (iteration 200)"),
            "go2w-a (iteration 200)"
        );
        assert_eq!(
            short_controller("/x/best.safetensors (iteration 3)"),
            "best.safetensors (iteration 3)"
        );
        assert_eq!(short_controller("zero"), "zero");
    }

    #[test]
    fn control_step_matches_the_environment() {
        // The final frame is the environment's last step run again on a copy: check the copy
        // against the environment itself at an ordinary step.
        let (robot, world, _) = setup(TerrainKind::Flat);
        let cfg = short_task();
        let mut env = RecoveryEnv::new(cfg.clone(), robot.clone(), world.clone(), 1, 9);
        env.training = false;
        env.reset();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut a = vec![0.0f32; env.num_actions];
        for i in 0..10 {
            a.iter_mut()
                .for_each(|x| *x = rng.random_range(-1.5f32..1.5));
            let mut copy = env.data(0).clone();
            env.step(&a);
            control_step(&robot, &cfg, &world, &mut copy, &a);
            assert_eq!(copy.qpos, env.data(0).qpos, "step {i}");
            assert_eq!(copy.qvel, env.data(0).qvel, "step {i}");
        }
    }

    #[test]
    fn filmstrip_has_six_frames_that_differ_from_start_to_end() {
        let (robot, world, spec) = setup(TerrainKind::Flat);
        let cfg = short_task();
        let mut ctrl = Controller::Random(Box::new(ChaCha8Rng::seed_from_u64(3)));
        let traj = record_episode(&robot, &world, &spec, &cfg, &mut ctrl, 11, 0).unwrap();
        let h = &traj.header;
        // The drop, then 1.5 s at 50 Hz plus the start.
        assert_eq!(traj.frames.len() - h.drop_frames, 76);
        assert!(traj.frames[0].time < -0.9 && traj.frames[h.drop_frames].time == 0.0);
        assert!(traj.frames.windows(2).all(|w| w[1].time > w[0].time));
        let r = render_trajectory(&traj, &robot, &world, 320, 240).unwrap();
        println!(
            "key frames: {:?}",
            r.keys
                .iter()
                .map(|k| (k.stage, traj.frames[k.frame].time, k.reached))
                .collect::<Vec<_>>()
        );
        assert_eq!(r.keys.len(), 6);
        assert!(r.keys.windows(2).all(|w| w[1].frame >= w[0].frame));
        assert_eq!(r.keys[0].frame, 0);
        assert_eq!(r.keys[5].frame, traj.frames.len() - 1);
        // The fall reaches the ground during the drop.
        assert!(r.keys[1].reached && r.keys[1].frame < h.drop_frames);
        // Six tiles of 160 x 120 in the layout, the first and last different.
        let f = &r.filmstrip;
        let (tw, th, gap, title, cap) = (160, 120, 6, 30, 40);
        assert_eq!(
            (f.width, f.height),
            (3 * tw + 4 * gap, title + 2 * (th + cap) + 2 * gap)
        );
        let tile = |k: usize| -> Vec<u8> {
            let (x0, y0) = (
                gap + (k % 3) * (tw + gap),
                title + (k / 3) * (th + cap + gap),
            );
            (0..th)
                .flat_map(|y| {
                    let s = 3 * ((y0 + y) * f.width + x0);
                    f.rgb[s..s + 3 * tw].to_vec()
                })
                .collect()
        };
        let tiles: Vec<Vec<u8>> = (0..6).map(tile).collect();
        for t in &tiles {
            // Every tile holds a rendered frame (many colours), not the background.
            let colours: std::collections::HashSet<&[u8]> = t.chunks(3).collect();
            assert!(colours.len() > 50, "{} colours", colours.len());
        }
        let differ = tiles[0]
            .chunks(3)
            .zip(tiles[5].chunks(3))
            .filter(|(a, b)| a != b)
            .count();
        let frac = differ as f64 / (tw * th) as f64;
        println!(
            "first and last tiles differ in {:.1}% of pixels",
            100.0 * frac
        );
        assert!(frac > 0.02, "{frac}");
        // The GIF holds one frame per 40 ms and the last; drawn one over the other, its
        // frames give the last frame's image.
        assert_eq!(&r.gif[..6], b"GIF89a");
        let mut dec = gif::DecodeOptions::new();
        dec.set_color_output(gif::ColorOutput::Indexed);
        let mut d = dec.read_info(&r.gif[..]).unwrap();
        let (mut n, mut canvas) = (0, vec![0u8; tw * th]);
        while let Some(fr) = d.read_next_frame().unwrap() {
            assert_eq!(fr.delay, 4);
            if n == 0 {
                assert_eq!((fr.width, fr.height), (160, 120));
            }
            for y in 0..fr.height as usize {
                for x in 0..fr.width as usize {
                    let v = fr.buffer[y * fr.width as usize + x];
                    if Some(v) != fr.transparent {
                        canvas[(fr.top as usize + y) * tw + fr.left as usize + x] = v;
                    }
                }
            }
            n += 1;
        }
        // Every second frame, and the last.
        assert_eq!(n, traj.frames.len() / 2 + 1);
        let mut fr = FrameRenderer::new(&robot, &world, 320, 240);
        let last = traj.frames.last().unwrap();
        let mut img = fr.half(last);
        caption(
            &mut img,
            6,
            6,
            &format!("t {}  policy", time_label(last.time)),
        );
        let mut want = vec![0u8; tw * th];
        quantize(&img, &mut want);
        assert!(
            canvas == want,
            "the composited GIF differs from the last frame"
        );
    }

    #[test]
    fn a_second_play_numbers_its_episodes_after_the_first() {
        let dir = std::env::temp_dir().join(format!("uprise-play-num-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(next_episode_number(&dir), 0, "a missing folder");
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(next_episode_number(&dir), 0, "an empty folder");
        for f in [
            "episode-000.gif",
            "episode-002-filmstrip.png",
            "notes.txt",
            "episode-x",
        ] {
            std::fs::write(dir.join(f), b"").unwrap();
        }
        assert_eq!(next_episode_number(&dir), 3);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn replay_renders_the_same_images_bit_for_bit() {
        let dir = std::env::temp_dir().join(format!("uprise-play-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut a = args(&dir.join("play"));
        // Terrain, so the heightfield path is covered too.
        a.terrain = "stairs".into();
        // A short episode: run's defaults are the paper's (2 s drop, 5 s); this test uses the
        // same code on the default task config, so keep it to one episode.
        run(a.clone()).unwrap();
        let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let gif0 = read(&dir.join("play/episode-000.gif"));
        let png0 = read(&dir.join("play/episode-000-filmstrip.png"));
        let traj = dir.join("play/episode-000.traj");
        let mut b = args(&dir.join("replay"));
        b.replay = Some(traj.clone());
        run(b).unwrap();
        let gif1 = read(&dir.join("replay/episode-000.gif"));
        let png1 = read(&dir.join("replay/episode-000-filmstrip.png"));
        assert!(gif0.len() > 10_000 && png0.len() > 10_000);
        assert!(gif0 == gif1, "GIF differs after replay");
        assert!(png0 == png1, "filmstrip differs after replay");

        // The PNG decodes to the filmstrip's size.
        let dec = png::Decoder::new(std::io::Cursor::new(&png0));
        let reader = dec.read_info().unwrap();
        let info = reader.info();
        assert_eq!((info.width, info.height), (3 * 160 + 24, 30 + 2 * 160 + 12));

        // A second replay into the same folder keeps the first's images.
        let mut again = args(&dir.join("replay"));
        again.replay = Some(traj.clone());
        again.width = 128;
        again.height = 96;
        let e = run(again).unwrap_err().to_string();
        assert!(
            e.contains("episode-000.gif: already there with other pixels"),
            "{e}"
        );
        assert!(read(&dir.join("replay/episode-000.gif")) == gif1);
        // The same replay again remakes them bit for bit, in place.
        let mut same = args(&dir.join("replay"));
        same.replay = Some(traj.clone());
        run(same).unwrap();
        assert!(read(&dir.join("replay/episode-000.gif")) == gif1);
        let left: Vec<_> = std::fs::read_dir(dir.join("replay")).unwrap().collect();
        assert_eq!(left.len(), 2, "no scratch folder left: {left:?}");
        // Replaying a file made for another robot fails, naming the file.
        let mut c = args(&dir.join("replay-kyon"));
        c.replay = Some(traj.clone());
        c.robot = Some("kyon".into());
        let e = run(c).unwrap_err().to_string();
        assert!(
            e.contains("episode-000.traj") && e.contains("'go2w'"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[cfg(feature = "rerun")]
    #[test]
    fn rerun_recording_is_written_and_reads_back() {
        let (robot, world, spec) = setup(TerrainKind::Flat);
        let cfg = short_task();
        let traj =
            record_episode(&robot, &world, &spec, &cfg, &mut Controller::Zero, 5, 0).unwrap();
        let dir = std::env::temp_dir().join(format!("uprise-rrd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ep.rrd");
        rrd::write(&traj, &robot, &world, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        println!(
            "{}: {} bytes for {} frames",
            path.display(),
            bytes.len(),
            traj.frames.len()
        );
        assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
        assert_eq!(&bytes[..4], b"RRF2");
        // Read it back with Rerun's own decoder: every message decodes, and the data is there.
        let file = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
        let (mut msgs, mut arrow, mut t_min) = (0, 0, i64::MAX);
        let time = rerun::TimelineName::from("time");
        for m in re_log_encoding::DecoderApp::decode_eager(file).unwrap() {
            let m = m.unwrap();
            msgs += 1;
            if let rerun::log::LogMsg::ArrowMsg(_, a) = &m {
                arrow += 1;
                let chunk = rerun::log::Chunk::from_arrow_msg(a).unwrap();
                if let Some(col) = chunk.timelines().get(&time) {
                    let first = col.times_raw().iter().copied().min().unwrap_or(i64::MAX);
                    t_min = t_min.min(first);
                }
            }
        }
        println!("{msgs} messages, {arrow} of them data, earliest time {t_min} ns");
        assert!(arrow > 0 && msgs > arrow, "{msgs} messages, {arrow} data");
        // The drop (negative times) is on the timeline too.
        assert!(
            t_min < 0,
            "the drop is missing from the timeline: earliest {t_min} ns"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
