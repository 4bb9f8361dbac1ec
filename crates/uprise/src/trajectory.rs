//! The trajectory file `uprise play` writes and `play --replay` re-renders without
//! simulating: one episode (the drop and the policy's part) as a compact binary file.
//!
//! Layout, little-endian:
//!
//! | bytes | what |
//! |---|---|
//! | 8 | magic `UPRTRAJ\0` |
//! | 4 | format version (`u32`, [`VERSION`]) |
//! | 4 + n | header length (`u32`) and the [`Header`] as JSON (robot, wheels, model fingerprint, terrain, frame spacing, reward-term names, outcome) |
//! | 4 | number of frames (`u32`) |
//! | per frame | time (`f64`, s, negative during the drop), `qpos` (`nq` x `f32`), reward (`f32`), reward terms (`f32` each), contact count (`u16`), then per contact the point and the force on the robot (6 x `f32`, world frame) |
//! | 8 | end mark `UPRTEND\0` |
//!
//! About 150 bytes per frame for the Go2-W: a 7 s episode at 50 frames/s is about 50 kB.
//! Loading checks every length, so a truncated file is an error that says where it ends, and
//! [`Trajectory::check_robot`] refuses a file recorded for another robot (by name, wheel mode
//! and a fingerprint of the model's bodies and collision shapes).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use uprise_robot::{Robot, WheelMode};
use uprise_sim::{Model, Shape, TerrainKind};

/// First bytes of every trajectory file.
pub const MAGIC: &[u8; 8] = b"UPRTRAJ\0";
/// Last bytes of every complete trajectory file.
pub const END: &[u8; 8] = b"UPRTEND\0";
/// The format version this build writes and reads.
pub const VERSION: u32 = 1;

/// A trajectory file that could not be read or does not fit.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", file.display())]
pub struct TrajectoryError {
    /// The file.
    pub file: PathBuf,
    /// What is wrong.
    pub message: String,
}

/// What a trajectory shows and how it was made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    /// Robot name (built-in name or settings file stem).
    pub robot: String,
    /// What `--robot` was (built-in name or settings path), to load it again.
    pub robot_source: String,
    /// Wheels driven or fixed.
    pub wheels: WheelMode,
    /// [`model_fingerprint`] of the robot's model, hex.
    pub model_fingerprint: String,
    /// Position coordinates per frame.
    pub nq: usize,
    /// Terrain kind.
    pub terrain: TerrainKind,
    /// Terrain difficulty in [0, 1] (unused on flat ground).
    pub difficulty: f64,
    /// Terrain seed.
    pub terrain_seed: u64,
    /// Spacing of the frames (s): the control period.
    pub dt: f64,
    /// Frames of the drop, before the policy's first step (frame `drop_frames` is `t = 0`).
    pub drop_frames: usize,
    /// Names of the reward terms stored per frame.
    pub term_names: Vec<String>,
    /// Who acted: `zero`, `random`, or the policy file.
    pub controller: String,
    /// Seed of the fall.
    pub seed: u64,
    /// Episode number within its `play` run.
    pub episode: usize,
    /// The paper's success test at the end of the episode.
    pub success: bool,
    /// Sum of the episode's rewards.
    pub episode_return: f64,
}

/// A contact at one frame: where, and the ground's force on the robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactRecord {
    /// Contact point (world, m).
    pub point: [f32; 3],
    /// Force on the robot (world, N).
    pub force: [f32; 3],
}

/// One recorded instant.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Time (s) from the policy's start; negative during the drop.
    pub time: f64,
    /// Position coordinates `[nq]` (free-joint base pose, then joints).
    pub qpos: Vec<f32>,
    /// Reward of the control step that ended here (0 during the drop).
    pub reward: f32,
    /// Reward terms of that step, as they enter the total, in `Header::term_names` order.
    pub terms: Vec<f32>,
    /// Contacts carrying force at the last physics step.
    pub contacts: Vec<ContactRecord>,
}

/// A recorded episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// What it is.
    pub header: Header,
    /// The frames, in time order.
    pub frames: Vec<Frame>,
}

/// FNV-1a, 64 bits: a stable hash of the model's shape (not its gains or masses).
struct Fnv(u64);

impl Fnv {
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01B3);
        }
    }
    fn u64(&mut self, x: u64) {
        self.bytes(&x.to_le_bytes());
    }
    fn f64(&mut self, x: f64) {
        self.u64(x.to_bits());
    }
}

/// Fingerprint of what a trajectory's frames depend on: body names, the tree, joint sizes,
/// body placements and every collision shape.
pub fn model_fingerprint(model: &Model) -> u64 {
    let mut h = Fnv(0xCBF2_9CE4_8422_2325);
    h.u64(model.nq as u64);
    for b in 0..model.nbody() {
        h.bytes(model.body_name[b].as_bytes());
        h.u64(model.body_parent[b] as u64);
        h.u64(model.body_joint[b].nq() as u64);
        for x in model.body_pos[b].to_array() {
            h.f64(x);
        }
    }
    for g in &model.geoms {
        h.u64(g.body as u64);
        let sizes = match g.shape {
            Shape::Sphere { radius } => [0.0, radius, 0.0, 0.0],
            Shape::Box { half } => [1.0, half.x, half.y, half.z],
            Shape::Cylinder {
                radius,
                half_length,
            } => [2.0, radius, half_length, 0.0],
            Shape::Capsule {
                radius,
                half_length,
            } => [3.0, radius, half_length, 0.0],
        };
        for x in sizes.into_iter().chain(g.pos.to_array()) {
            h.f64(x);
        }
        for x in g.rot.to_cols_array() {
            h.f64(x);
        }
    }
    h.0
}

/// Reads fields off a byte slice; every short read is a truncation error.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &dyn Fn() -> String) -> Result<&'a [u8], String> {
        if self.bytes.len() - self.at < n {
            return Err(format!(
                "truncated: the file ends at byte {} inside {} (is it complete?)",
                self.bytes.len(),
                what()
            ));
        }
        let s = &self.bytes[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u16(&mut self, what: &dyn Fn() -> String) -> Result<u16, String> {
        Ok(u16::from_le_bytes(self.take(2, what)?.try_into().unwrap()))
    }
    fn u32(&mut self, what: &dyn Fn() -> String) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn f32s(
        &mut self,
        out: &mut Vec<f32>,
        n: usize,
        what: &dyn Fn() -> String,
    ) -> Result<(), String> {
        let b = self.take(4 * n, what)?;
        out.extend(
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap())),
        );
        Ok(())
    }
}

impl Trajectory {
    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let h = &self.header;
        let json = serde_json::to_vec(h).expect("header serialises");
        let mut b = Vec::with_capacity(64 + json.len() + self.frames.len() * (8 + 4 * h.nq + 64));
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(json.len() as u32).to_le_bytes());
        b.extend_from_slice(&json);
        b.extend_from_slice(&(self.frames.len() as u32).to_le_bytes());
        for f in &self.frames {
            assert_eq!(f.qpos.len(), h.nq, "frame qpos size");
            assert_eq!(f.terms.len(), h.term_names.len(), "frame term count");
            b.extend_from_slice(&f.time.to_le_bytes());
            for x in f.qpos.iter().chain([&f.reward]).chain(&f.terms) {
                b.extend_from_slice(&x.to_le_bytes());
            }
            let n = f.contacts.len().min(u16::MAX as usize);
            b.extend_from_slice(&(n as u16).to_le_bytes());
            for c in &f.contacts[..n] {
                for x in c.point.iter().chain(&c.force) {
                    b.extend_from_slice(&x.to_le_bytes());
                }
            }
        }
        b.extend_from_slice(END);
        b
    }

    /// Parses a file's bytes; `file` names it in errors.
    pub fn from_bytes(bytes: &[u8], file: &Path) -> Result<Trajectory, TrajectoryError> {
        Self::parse(bytes).map_err(|message| TrajectoryError {
            file: file.to_path_buf(),
            message,
        })
    }

    fn parse(bytes: &[u8]) -> Result<Trajectory, String> {
        let mut r = Reader { bytes, at: 0 };
        let fixed = |s: &'static str| move || s.to_string();
        let magic = r.take(8, &fixed("the magic number"))?;
        if magic != MAGIC {
            return Err("not an uprise trajectory file (wrong magic number)".into());
        }
        let version = r.u32(&fixed("the version"))?;
        if version != VERSION {
            return Err(format!(
                "trajectory format version {version}; this build reads version {VERSION}"
            ));
        }
        let len = r.u32(&fixed("the header length"))? as usize;
        let json = r.take(len, &fixed("the header"))?;
        let header: Header =
            serde_json::from_slice(json).map_err(|e| format!("bad header: {e}"))?;
        let count = r.u32(&fixed("the frame count"))? as usize;
        let (nq, nt) = (header.nq, header.term_names.len());
        // The header's numbers, before they size anything: a frame takes at least its
        // time, coordinates, reward, terms and contact count.
        let frame_bytes = nq
            .saturating_add(1 + nt)
            .saturating_mul(4)
            .saturating_add(10);
        if count.saturating_mul(frame_bytes) > bytes.len() - r.at {
            return Err(format!(
                "truncated, or a bad header: its count of {count} frames, of nq = {nq} coordinates and {nt} reward terms, needs at least {} bytes; {} are left",
                count.saturating_mul(frame_bytes),
                bytes.len() - r.at
            ));
        }
        if !(header.dt.is_finite() && header.dt > 0.0 && header.dt <= 1e3) {
            return Err(format!(
                "bad header: dt = {} (s) is not in (0, 1000]",
                header.dt
            ));
        }
        if !(0.0..=1.0).contains(&header.difficulty) {
            return Err(format!(
                "bad header: difficulty = {} is not in [0, 1]",
                header.difficulty
            ));
        }
        if header.drop_frames > count {
            return Err(format!(
                "bad header: drop_frames = {} exceeds the {count} frames",
                header.drop_frames
            ));
        }
        let mut frames = Vec::with_capacity(count.min(1 << 20));
        for k in 0..count {
            let what = || format!("frame {} of {count}", k + 1);
            let time = f64::from_le_bytes(r.take(8, &what)?.try_into().unwrap());
            let mut v = Vec::with_capacity(nq + 1 + nt);
            r.f32s(&mut v, nq + 1 + nt, &what)?;
            let terms = v.split_off(nq + 1);
            let reward = v.pop().expect("reward");
            let nc = r.u16(&what)? as usize;
            let mut c = Vec::with_capacity(6 * nc);
            r.f32s(&mut c, 6 * nc, &what)?;
            // A frame is drawn from these: a non-finite value, or a clock that runs back or
            // far off, is a damaged file, not a picture.
            let last = frames.last().map_or(f64::NEG_INFINITY, |f: &Frame| f.time);
            let bad_time = if !time.is_finite() || time.abs() > 1e9 {
                Some("not a time of an episode".to_string())
            } else if time < last {
                Some(format!("before the previous frame's {last} s"))
            } else {
                None
            };
            if let Some(why) = bad_time {
                return Err(format!("{}: time {time:e} s is {why}", what()));
            }
            let bad = { v.iter().chain([&reward]).chain(&terms).chain(&c) }
                .find(|x| !x.is_finite())
                .copied();
            if let Some(x) = bad {
                return Err(format!("{}: holds {x}", what()));
            }
            let contacts = c
                .chunks_exact(6)
                .map(|x| ContactRecord {
                    point: [x[0], x[1], x[2]],
                    force: [x[3], x[4], x[5]],
                })
                .collect();
            frames.push(Frame {
                time,
                qpos: v,
                reward,
                terms,
                contacts,
            });
        }
        let end = r.take(8, &fixed("the end mark"))?;
        if end != END {
            return Err("bad end mark: the frames do not match the header".into());
        }
        if r.at != bytes.len() {
            return Err(format!("{} bytes after the end mark", bytes.len() - r.at));
        }
        Ok(Trajectory { header, frames })
    }

    /// Writes the file atomically (a temporary file renamed into place).
    pub fn save(&self, path: &Path) -> Result<(), TrajectoryError> {
        let err = |e: std::io::Error| TrajectoryError {
            file: path.to_path_buf(),
            message: e.to_string(),
        };
        let tmp = path.with_extension("traj.tmp");
        std::fs::write(&tmp, self.to_bytes()).map_err(err)?;
        std::fs::rename(&tmp, path).map_err(err)
    }

    /// Reads a file.
    pub fn load(path: &Path) -> Result<Trajectory, TrajectoryError> {
        let bytes = std::fs::read(path).map_err(|e| TrajectoryError {
            file: path.to_path_buf(),
            message: format!("cannot read: {e}"),
        })?;
        Trajectory::from_bytes(&bytes, path)
    }

    /// Checks that this trajectory was recorded for `robot` (name, wheel mode, model);
    /// `file` names it in the error.
    pub fn check_robot(&self, robot: &Robot, file: &Path) -> Result<(), TrajectoryError> {
        let h = &self.header;
        let err = |message: String| {
            Err(TrajectoryError {
                file: file.to_path_buf(),
                message,
            })
        };
        if h.robot != robot.name {
            return err(format!(
                "recorded for robot '{}' ({} wheels, {} position coordinates), not for '{}' \
                 ({} position coordinates)",
                h.robot,
                wheel_name(h.wheels),
                h.nq,
                robot.name,
                robot.model.nq
            ));
        }
        if h.wheels != robot.wheels {
            return err(format!(
                "recorded for '{}' with {} wheels, not {} wheels",
                h.robot,
                wheel_name(h.wheels),
                wheel_name(robot.wheels)
            ));
        }
        let fp = format!("{:016x}", model_fingerprint(&robot.model));
        if h.nq != robot.model.nq || h.model_fingerprint != fp {
            return err(format!(
                "recorded for a different model of '{}' (fingerprint {}, {} position \
                 coordinates; this one: {fp}, {}): its bodies or collision shapes changed",
                h.robot, h.model_fingerprint, h.nq, robot.model.nq
            ));
        }
        Ok(())
    }
}

/// `active` or `fixed`.
pub fn wheel_name(w: WheelMode) -> &'static str {
    match w {
        WheelMode::Active => "active",
        WheelMode::Fixed => "fixed",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uprise_sim::model::Options;

    fn sample(robot: &Robot, frames: usize) -> Trajectory {
        let nq = robot.model.nq;
        Trajectory {
            header: Header {
                robot: robot.name.clone(),
                robot_source: robot.name.clone(),
                wheels: robot.wheels,
                model_fingerprint: format!("{:016x}", model_fingerprint(&robot.model)),
                nq,
                terrain: TerrainKind::Flat,
                difficulty: 0.5,
                terrain_seed: 3,
                dt: 0.02,
                drop_frames: 2,
                term_names: vec!["a".into(), "b".into()],
                controller: "zero".into(),
                seed: 7,
                episode: 0,
                success: false,
                episode_return: 1.5,
            },
            frames: (0..frames)
                .map(|k| Frame {
                    time: (k as f64 - 2.0) * 0.02,
                    qpos: (0..nq).map(|i| (i * k) as f32 * 0.01).collect(),
                    reward: k as f32,
                    terms: vec![0.5, -(k as f32)],
                    contacts: (0..k % 3)
                        .map(|c| ContactRecord {
                            point: [c as f32, 1.0, 0.0],
                            force: [0.0, 0.0, 10.0 * k as f32],
                        })
                        .collect(),
                })
                .collect(),
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let robot = Robot::load("go2w", WheelMode::Active, Options::default()).unwrap();
        let t = sample(&robot, 9);
        let bytes = t.to_bytes();
        let back = Trajectory::from_bytes(&bytes, Path::new("x.traj")).unwrap();
        assert_eq!(back, t);
        back.check_robot(&robot, Path::new("x.traj")).unwrap();
    }

    #[test]
    fn another_robot_or_a_truncated_file_is_a_clear_error() {
        let go2w = Robot::load("go2w", WheelMode::Active, Options::default()).unwrap();
        let kyon = Robot::load("kyon", WheelMode::Active, Options::default()).unwrap();
        let fixed = Robot::load("go2w", WheelMode::Fixed, Options::default()).unwrap();
        let dir = std::env::temp_dir().join(format!("uprise-traj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ep.traj");
        let t = sample(&go2w, 20);
        t.save(&path).unwrap();
        let loaded = Trajectory::load(&path).unwrap();

        let e = loaded.check_robot(&kyon, &path).unwrap_err().to_string();
        println!("{e}");
        assert!(e.contains(&path.display().to_string()), "{e}");
        assert!(
            e.contains("recorded for robot 'go2w'") && e.contains("not for 'kyon'"),
            "{e}"
        );

        let e = loaded.check_robot(&fixed, &path).unwrap_err().to_string();
        println!("{e}");
        assert!(e.contains("active wheels, not fixed wheels"), "{e}");

        // A model whose shapes changed under the same name.
        let mut changed = go2w.clone();
        if let Shape::Box { half } = &mut changed.model.geoms[0].shape {
            *half *= 1.1;
        } else {
            changed.model.geoms[0].pos.x += 0.01;
        }
        let e = loaded.check_robot(&changed, &path).unwrap_err().to_string();
        println!("{e}");
        assert!(e.contains("different model of 'go2w'"), "{e}");

        // Truncated anywhere: in the frames, in the header, in the magic number.
        let bytes = std::fs::read(&path).unwrap();
        for cut in [bytes.len() - 1, bytes.len() / 2, 30, 5] {
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let e = Trajectory::load(&path).unwrap_err().to_string();
            println!("cut at {cut}: {e}");
            assert!(e.starts_with(&path.display().to_string()), "{e}");
            assert!(e.contains("truncated"), "{e}");
        }
        let e = Trajectory::from_bytes(&bytes[..bytes.len() / 2], &path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("of 20"), "names the frame: {e}");
        // Frames whose values cannot be drawn: a NaN time, a time far off, a NaN coordinate. The first frame's time follows the 16 bytes before the JSON, the JSON
        // and the frame count (u32).
        let b = t.to_bytes();
        let first = 16 + u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize + 4;
        for (offset, value, want) in [
            (
                0,
                f64::NAN.to_le_bytes().to_vec(),
                "frame 1 of 20: time NaN s",
            ),
            (
                0,
                1e300f64.to_le_bytes().to_vec(),
                "frame 1 of 20: time 1e300",
            ),
            (
                8,
                f32::NAN.to_le_bytes().to_vec(),
                "frame 1 of 20: holds NaN",
            ),
        ] {
            let mut out = b.clone();
            out[first + offset..first + offset + value.len()].copy_from_slice(&value);
            let e = Trajectory::from_bytes(&out, &path).unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        }
        // A header whose numbers the file cannot hold, or that cannot be right, is refused
        // before it sizes anything.
        let edit = |f: &dyn Fn(&mut Header)| {
            // Magic (8 bytes), version and header length (u32 each), the header's JSON.
            let b = t.to_bytes();
            let n = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
            let mut h: Header = serde_json::from_slice(&b[16..16 + n]).unwrap();
            f(&mut h);
            let json = serde_json::to_vec(&h).unwrap();
            let mut out = b[..12].to_vec();
            out.extend((json.len() as u32).to_le_bytes());
            out.extend(&json);
            out.extend(&b[16 + n..]);
            Trajectory::from_bytes(&out, &path).unwrap_err().to_string()
        };
        let e = edit(&|h| h.nq = 1 << 40);
        assert!(e.contains("needs at least"), "{e}");
        for (f, want) in [
            (
                &(|h: &mut Header| h.dt = 0.0) as &dyn Fn(&mut Header),
                "dt = 0",
            ),
            (&|h: &mut Header| h.dt = -1.0, "dt = -1"),
            (&|h: &mut Header| h.difficulty = 5.0, "difficulty = 5"),
            (
                &|h: &mut Header| h.drop_frames = 1_000_000_000,
                "drop_frames = 1000000000",
            ),
        ] {
            let e = edit(f);
            assert!(e.contains(want) && e.contains("bad header"), "{e}");
        }
        // Not a trajectory at all.
        std::fs::write(&path, b"PNG and other things that are not trajectories").unwrap();
        let e = Trajectory::load(&path).unwrap_err().to_string();
        assert!(e.contains("not an uprise trajectory"), "{e}");
        let e = Trajectory::load(&dir.join("missing.traj"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("missing.traj") && e.contains("cannot read"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
